// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core.format_table: rows of numbers (and labels) as printf-exact text (TextTableJob),
// for the BVH motion block and the CSV that python/microcap writes.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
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
  m.def("format_table", [](const DoubleArray& values, const std::vector<std::string>& column_specs,
                           const std::vector<std::string>& labels, const std::string& separator) {
    const std::vector<TextColumn> columns = parse_columns(column_specs);
    std::size_t numeric = 0;
    for (const TextColumn& c : columns) numeric += c.kind != TextColumn::Kind::label;
    check_shape(values, "values", {-1, py::ssize_t(numeric)}, "rows");
    if (separator.size() != 1) throw py::value_error("separator: expected one character, got '" + separator + "'");
    const std::vector<std::string_view> label_views(labels.begin(), labels.end());
    TextTableJob job;
    job.row_count = std::size_t(values.shape(0));
    job.values = {values.data(), job.row_count * numeric};
    job.columns = columns;
    job.labels = label_views;
    job.separator = separator[0];
    // Room for every row at 24 bytes a number (the longest %.17g, or %.6f below 1e16) plus the
    // labels; the rare longer row makes the job stop early, and the rest follows in more rounds.
    std::size_t longest_label = 0;
    for (const auto& l : labels) longest_label = std::max(longest_label, l.size());
    std::size_t row_bytes = columns.size() * (24 + longest_label) + 1;
    std::string text(std::max<std::size_t>(1, job.row_count) * row_bytes, '\0');
    std::size_t used = 0;
    std::string why;
    if (!job.Validate(&why)) throw py::value_error(why);
    bool ok = true;
    {
      py::gil_scoped_release release;
      while (ok && job.first_row < job.row_count) {
        if (text.size() - used < row_bytes) text.resize(text.size() * 2);
        job.out = {text.data() + used, text.size() - used};
        std::size_t rows = 0, bytes = 0;
        ok = job.Run(&rows, &bytes, &why);
        if (!ok && text.size() < (std::size_t(1) << 32)) {  // one row longer than the room: grow
          text.resize(text.size() * 2);
          ok = true;
          continue;
        }
        job.first_row += rows;
        used += bytes;
      }
    }
    if (!ok) throw py::value_error(why);
    return py::bytes(text.data(), used);
  }, py::arg("values"), py::arg("columns"), py::arg("labels") = std::vector<std::string>{},
     py::arg("separator") = " ",
     "Rows of values (R, numeric columns) float64 as text, each row ended by a newline: columns "
     "are 'f<p>' (printf %.<p>f), 'g<p>' (%.<p>g) or 's' (labels[row % len(labels)], no value), "
     "joined by separator. Byte for byte what printf writes. Returns bytes.");
}
