// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core: the native core for Python. Arrays cross without copies when they are already
// C-contiguous float32 (anything else is converted once); every shape is checked and a mismatch
// says "expected ..., got ..."; the GIL is released around native loops. No C++ exception leaves
// a binding except the ones pybind11 turns into Python exceptions (ValueError, KeyError, ...).
// Each stage has its binding file (bind_*.cpp); this one makes the module of them.
#include <pybind11/pybind11.h>

#include "bind_support.h"

PYBIND11_MODULE(_core, m) {
  m.doc() = "MicroCap native core: quaternions, H-Anim skeleton, dynamics model, kinematics.";
  m.attr("__version__") = "0.1.0";
  using namespace microcap::bind;
  bind_quat(m);
  bind_body(m);
  bind_solve(m);
  bind_source(m);
  bind_pose(m);
  bind_take(m);
  bind_record(m);
  bind_skin(m);
  bind_text(m);
}
