// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/quat.h"

namespace microcap {

const char* to_string(QuatStatus status) {
  switch (status) {
    case QuatStatus::ok: return "ok";
    case QuatStatus::not_finite: return "quaternion has a NaN or infinite component";
    case QuatStatus::zero_norm: return "quaternion has zero norm";
  }
  return "unknown quaternion status";
}

void make_continuous(std::span<Quat> sequence) {
  HemisphereTracker tracker;
  for (Quat& q : sequence) q = tracker.next(q);
}

}  // namespace microcap
