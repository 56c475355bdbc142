# SPDX-License-Identifier: GPL-3.0-or-later
"""The bundled LOA-1 rig against the H-Anim default joint centres, and the loader's errors as
Python sees them."""
import csv
import json
import os

import numpy as np
import pytest

import microcap


def read_hanim_csv(path):
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(line for line in f if not line.startswith("#"))]
    header, body = rows[0], rows[1:]
    return [dict(zip(header, r)) for r in body]


def test_loa1_matches_the_hanim_default_joint_centres(shared_data, loa1):
    rows = read_hanim_csv(os.path.join(shared_data, "hanim", "hanim2_default_joint_centers.csv"))
    loa1_rows = {r["name"]: r for r in rows if r["loa1"] == "1"}
    assert sorted(loa1_rows) == sorted(loa1.joint_names)
    for j, name in enumerate(loa1.joint_names):
        row = loa1_rows[name]
        expected = [float(row["x"]), float(row["y"]), float(row["z"])]
        np.testing.assert_allclose(loa1.rest_positions[j], expected, atol=1e-6, err_msg=name)
        parent = loa1.parents[j]
        assert (loa1.joint_names[parent] if parent >= 0 else "") == row["parent_loa1"], name


def test_loa1_sites_match_the_hanim_sites(shared_data, loa1):
    rows = {r["name"]: r for r in
            read_hanim_csv(os.path.join(shared_data, "hanim", "hanim2_sites_subset.csv"))}
    for i, name in enumerate(loa1.site_names):
        row = rows[name]
        np.testing.assert_allclose(loa1.site_positions[i],
                                   [float(row["x"]), float(row["y"]), float(row["z"])], atol=1e-6)


def test_loa1_summary(loa1):
    assert len(loa1) == 17
    assert loa1.joint_names[0] == "humanoid_root"
    assert loa1.centre_of_gravity == "sacroiliac"
    counts = dict(zip(loa1.joint_names, loa1.dof_counts))
    assert (counts["l_shoulder"], counts["l_elbow"], counts["l_radiocarpal"]) == (3, 2, 2)
    assert counts["r_knee"] == 1
    assert "17 joints" in repr(loa1)


def test_scaling_from_python():
    tall = microcap.load_skeleton(height=1.9)
    base = microcap.load_skeleton()
    np.testing.assert_allclose(tall.rest_positions, base.rest_positions * (1.9 / 1.7504), atol=1e-5)
    fitted = microcap.load_skeleton(segment_lengths={"l_forearm": 0.3})
    e, w = fitted.index("l_elbow"), fitted.index("l_radiocarpal")
    assert np.linalg.norm(fitted.rest_positions[w] - fitted.rest_positions[e]) == pytest.approx(0.3)


def test_loader_errors_name_file_and_joint(tmp_path):
    rig = json.load(open(microcap.rig_path()))
    del rig["joints"][3]["center"]
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(rig))
    with pytest.raises(ValueError, match=r"broken\.json: joint 'l_knee': missing field 'center'"):
        microcap.Skeleton.load(str(path))
    rig = json.load(open(microcap.rig_path()))
    rig["joints"][4]["parent"] = "l_kne"
    with pytest.raises(ValueError, match="joint 'l_talocrural': unknown parent 'l_kne'"):
        microcap.Skeleton.from_json(json.dumps(rig), "edited.json")
    with pytest.raises(FileNotFoundError, match="bundled rigs: hanim/loa1"):
        microcap.rig_path("hanim/loa9")
    with pytest.raises(KeyError, match="no joint 'tail'"):
        microcap.load_skeleton().index("tail")
