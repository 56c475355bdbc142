// SPDX-License-Identifier: GPL-3.0-or-later
// Tables of numbers as text, as printf would write them: the BVH motion block and the CSV rows
// that `microcap convert` writes (python/microcap/bvh.py, motion.py).
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>

namespace microcap {

// One column of the text: a value as printf's "%.<precision>f" (fixed) or "%.<precision>g"
// (general), byte for byte (std::to_chars, correctly rounded like glibc's printf), or a label
// (labels[row % labels.size()]), which takes no value.
struct TextColumn {
  enum class Kind : std::uint8_t { fixed, general, label };
  Kind kind = Kind::fixed;
  int precision = 6;
};

// Rows of `values` (row-major, one value per non-label column) written from first_row on, each
// column after the first preceded by `separator` and each row ended by '\n', as many whole rows
// as fit in `out`. Run() allocates nothing; the caller writes out's first *bytes and calls again
// from first_row + *rows until every row is written.
struct TextTableJob {
  std::size_t row_count = 0;
  std::span<const double> values;             // row_count * (non-label columns)
  std::span<const TextColumn> columns;
  std::span<const std::string_view> labels;   // needed when a column is a label
  char separator = ' ';
  std::size_t first_row = 0;
  std::span<char> out;

  bool Validate(std::string* why = nullptr) const;
  // false (why set) when invalid, or when not even the first row fits in out.
  bool Run(std::size_t* rows, std::size_t* bytes, std::string* why = nullptr) const;
};

}  // namespace microcap
