// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core bindings for device discovery (placeholder until `microcap devices` lands).
#include <pybind11/pybind11.h>

namespace py = pybind11;

void bind_devices(py::module_& m) { (void)m; }
