// SPDX-License-Identifier: GPL-3.0-or-later
// What the binding files (bind_*.cpp, one per stage; module.cpp calls them) share: the checks
// that make every binding print shapes and refuse caller buffers with the same words, and the
// views of numpy arrays as the core's types.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstddef>
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "microcap/body/quat.h"
#include "microcap/simd/fp_env.h"

namespace microcap::bind {

namespace py = pybind11;

// In module.cpp's order: types before the functions whose signatures name them (pybind11 writes
// a type's Python name into a docstring only once the type is registered).
void bind_quat(py::module_& m);    // bind_quat.cpp: the quat submodule
void bind_body(py::module_& m);    // bind_body.cpp: Skeleton, kinematics, restriction, Jacobian
void bind_solve(py::module_& m);   // bind_solve.cpp: calibrate, solve, filter_orientations
void bind_source(py::module_& m);  // bind_source.cpp: protocols, Decoder, Source, device discovery
void bind_pose(py::module_& m);    // bind_pose.cpp: pose_skeleton, PoseMapper
void bind_take(py::module_& m);    // bind_take.cpp: read_take
void bind_record(py::module_& m);  // bind_record.cpp: NativeTakeWriter, CounterOrder, Recorder
void bind_skin(py::module_& m);    // bind_skin.cpp: Skin, build_skin
void bind_text(py::module_& m);    // bind_text.cpp: format_table_into

using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

// "(3, 17, 4)", or "(5,)" for one axis.
inline std::string shape_string(const py::array& a) {
  std::ostringstream s;
  s << "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s << (i ? ", " : "") << a.shape(i);
  s << (a.ndim() == 1 ? ",)" : ")");
  return s.str();
}

// A caller's output buffer must be float32, C-contiguous, writeable and 4-byte aligned (numpy
// can make unaligned float32 views of byte buffers, and writing floats there is undefined).
inline void require_writable_float32(const py::array& a, const char* name) {
  if (!a.dtype().equal(py::dtype::of<float>())) {
    throw py::type_error(std::string(name) + ": expected dtype float32, got " +
                         std::string(py::str(a.dtype())));
  }
  if (!(a.flags() & py::array::c_style)) {
    throw py::value_error(std::string(name) + ": expected a C-contiguous array");
  }
  if (!a.writeable()) throw py::value_error(std::string(name) + ": array is read-only");
  if (reinterpret_cast<std::uintptr_t>(a.data()) % alignof(float) != 0) {
    throw py::value_error(std::string(name) + ": the array's data is not aligned to 4 bytes");
  }
}

// Checks `a` against `expected`, where -1 means "any size" and is printed as `wildcard`.
void check_shape(const py::array& a, const char* name, std::initializer_list<py::ssize_t> expected,
                 const char* wildcard = "N");

// An output buffer: the caller's (checked: float32, C-contiguous, writeable, exact shape) or new.
FloatArray output_array(const std::optional<py::array>& given, const char* name,
                        const std::vector<py::ssize_t>& shape);

// Input data, viewed in place. numpy can make float32 views that are not 4-byte aligned (from
// byte buffers); reading those as floats is undefined, so they are refused by name.
const float* floats(const FloatArray& a, const char* name);
const Quat* quats(const FloatArray& a, const char* name);
const Vec3* vecs(const FloatArray& a, const char* name);
// Arrays made here (or checked by output_array) are aligned.
inline Quat* quats(FloatArray& a) { return reinterpret_cast<Quat*>(a.mutable_data()); }
inline Vec3* vecs(FloatArray& a) { return reinterpret_cast<Vec3*>(a.mutable_data()); }

// Native work runs without the GIL and with denormals flushed, like the core's own jobs.
template <typename Work>
void run_native(Work&& work) {
  py::gil_scoped_release release;
  const ScopedFlushDenormals flush;
  work();
}

// job.Run(&why) without the GIL; a ValueError with its message when it fails.
template <typename Job>
void run_job(const Job& job) {
  std::string why;
  bool ok;
  {
    py::gil_scoped_release release;
    ok = job.Run(&why);
  }
  if (!ok) throw py::value_error(why);
}

// Refuses NaN or infinity anywhere in `a`, naming the first bad group of `width` values by its
// flat index over the leading axes.
void require_finite(const FloatArray& a, const char* name, std::size_t width);

// The shape without its last `drop` axes.
std::vector<py::ssize_t> leading_shape(const py::array& a, py::ssize_t drop);

// ValueError unless the last axis is `width` values of `what`.
void check_width(const py::array& a, const char* name, int width, const char* what);

}  // namespace microcap::bind
