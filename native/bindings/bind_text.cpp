// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core.format_table_into: rows of numbers (and labels) as printf-exact text
// (TextTableJob) into the caller's buffer, for the BVH motion block and the CSV that
// python/microcap writes.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <string>
#include <string_view>
#include <vector>

#include "bind_support.h"
#include "microcap/text/table.h"

namespace py = pybind11;
using namespace microcap;

namespace {

// "f6" is %.6f, "g9" %.9g, "s" a label.
std::vector<TextColumn> parse_columns(const std::vector<std::string>& specs) {
  std::vector<TextColumn> columns;
  for (const std::string& spec : specs) {
    TextColumn col;
    if (spec == "s") {
      col.kind = TextColumn::Kind::label;
    } else if (spec.size() >= 2 && (spec[0] == 'f' || spec[0] == 'g') &&
               spec.find_first_not_of("0123456789", 1) == std::string::npos && spec.size() <= 3) {
      col.kind = spec[0] == 'f' ? TextColumn::Kind::fixed : TextColumn::Kind::general;
      col.precision = std::stoi(spec.substr(1));
    } else {
      throw py::value_error("columns: expected 'f<precision>', 'g<precision>' or 's', got '" + spec + "'");
    }
    columns.push_back(col);
  }
  return columns;
}

}  // namespace

void microcap::bind::bind_text(py::module_& m) {
  using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;
  m.def("format_table_into", [](const DoubleArray& values, const std::vector<std::string>& column_specs,
                                const std::vector<std::string>& labels, const std::string& separator,
                                py::buffer out, std::size_t first_row) {
    const std::vector<TextColumn> columns = parse_columns(column_specs);
    std::size_t numeric = 0;
    for (const TextColumn& c : columns) numeric += c.kind != TextColumn::Kind::label;
    check_shape(values, "values", {-1, py::ssize_t(numeric)}, "rows");
    if (separator.size() != 1) throw py::value_error("separator: expected one character, got '" + separator + "'");
    const py::buffer_info buffer = out.request(true);
    if (buffer.ndim != 1 || buffer.itemsize != 1) throw py::value_error("out: expected a writable bytearray");
    const std::vector<std::string_view> label_views(labels.begin(), labels.end());
    TextTableJob job;
    job.row_count = std::size_t(values.shape(0));
    job.values = {values.data(), job.row_count * numeric};
    job.columns = columns;
    job.labels = label_views;
    job.separator = separator[0];
    job.first_row = first_row;
    job.out = {static_cast<char*>(buffer.ptr), std::size_t(buffer.size)};
    std::string why;
    if (!job.Validate(&why)) throw py::value_error(why);
    std::size_t rows = 0, bytes = 0;
    bool ok;
    {
      py::gil_scoped_release release;
      ok = job.Run(&rows, &bytes, &why);
    }
    if (!ok) throw py::value_error(why);
    return py::make_tuple(rows, bytes);
  }, py::arg("values"), py::arg("columns"), py::arg("labels"), py::arg("separator"), py::arg("out"),
     py::arg("first_row") = 0,
     "Rows of values (R, numeric columns) float64 from first_row on, as text into out (a "
     "bytearray), as many whole rows as fit, each ended by a newline: columns are 'f<p>' (printf "
     "%.<p>f), 'g<p>' (%.<p>g) or 's' (labels[row % len(labels)], no value), joined by "
     "separator; byte for byte what printf writes (TextTableJob). Returns (rows, bytes) written; "
     "ValueError when not even one row fits.");
}
