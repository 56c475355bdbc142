# SPDX-License-Identifier: GPL-3.0-or-later
"""Sums JUnit XML reports (ctest, pytest) into one closing line: 'tests: N passed, N failed'.
A report that is missing or unreadable (its suite died before writing it) counts as one failure."""
import sys
import xml.etree.ElementTree as ET

passed = failed = skipped = 0
for path in sys.argv[1:]:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        print(f"{path}: missing or unreadable report ({exc}); counted as one failure")
        failed += 1
        continue
    for case in root.iter("testcase"):
        if case.find("failure") is not None or case.find("error") is not None:
            failed += 1
        elif case.find("skipped") is not None:
            skipped += 1
        else:
            passed += 1
print(f"tests: {passed} passed, {failed} failed, {skipped} skipped")
