// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/sample.h"

namespace microcap {

const char* to_string(DropReason reason) {
  switch (reason) {
    case DropReason::garbage: return "bytes outside any frame";
    case DropReason::bad_checksum: return "frame with a wrong checksum";
    case DropReason::bad_length: return "impossible length field";
    case DropReason::malformed: return "frame whose payload does not parse";
    case DropReason::bad_orientation: return "orientation that is NaN, infinite or zero";
    case DropReason::count_: break;
  }
  return "unknown drop reason";
}

}  // namespace microcap
