// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/text/table.h"

#include <charconv>
#include <cstring>

namespace microcap {

bool TextTableJob::Validate(std::string* why) const {
  auto fail = [why](std::string message) {
    if (why) *why = std::move(message);
    return false;
  };
  if (columns.empty()) return fail("TextTableJob: no columns");
  std::size_t per_row = 0;
  bool labelled = false;
  for (std::size_t c = 0; c < columns.size(); ++c) {
    const TextColumn& col = columns[c];
    if (col.kind == TextColumn::Kind::label) {
      labelled = true;
      continue;
    }
    if (col.precision < 0 || col.precision > 17) {
      return fail("TextTableJob: column " + std::to_string(c) + ": precision must be 0..17, got " +
                  std::to_string(col.precision));
    }
    ++per_row;
  }
  if (labelled && labels.empty()) return fail("TextTableJob: a label column but no labels");
  if (values.size() != row_count * per_row) {
    return fail("TextTableJob: values: expected " + std::to_string(row_count * per_row) + " (" +
                std::to_string(row_count) + " rows x " + std::to_string(per_row) +
                " numeric columns), got " + std::to_string(values.size()));
  }
  if (first_row > row_count) {
    return fail("TextTableJob: first_row " + std::to_string(first_row) + " is past the " +
                std::to_string(row_count) + " rows");
  }
  return true;
}

bool TextTableJob::Run(std::size_t* rows, std::size_t* bytes, std::string* why) const {
  *rows = *bytes = 0;
  if (!Validate(why)) return false;
  std::size_t per_row = 0;
  for (const TextColumn& col : columns) per_row += col.kind != TextColumn::Kind::label;
  char* const begin = out.data();
  char* const end = begin + out.size();
  char* at = begin;
  for (std::size_t r = first_row; r < row_count; ++r) {
    const double* v = values.data() + r * per_row;
    char* p = at;
    bool fits = true;
    for (std::size_t c = 0; c < columns.size() && fits; ++c) {
      if (c > 0) {
        if (p == end) {
          fits = false;
          break;
        }
        *p++ = separator;
      }
      const TextColumn& col = columns[c];
      if (col.kind == TextColumn::Kind::label) {
        const std::string_view label = labels[r % labels.size()];
        if (std::size_t(end - p) < label.size()) {
          fits = false;
          break;
        }
        std::memcpy(p, label.data(), label.size());
        p += label.size();
        continue;
      }
      const auto format = col.kind == TextColumn::Kind::fixed ? std::chars_format::fixed
                                                              : std::chars_format::general;
      const auto result = std::to_chars(p, end, *v++, format, col.precision);
      if (result.ec != std::errc()) {
        fits = false;
        break;
      }
      p = result.ptr;
    }
    if (!fits || p == end) {  // the row, or its newline, does not fit: stop before it
      if (r == first_row) {
        if (why) *why = "TextTableJob: row " + std::to_string(r) + " does not fit in out";
        return false;
      }
      break;
    }
    *p++ = '\n';
    at = p;
    ++*rows;
  }
  *bytes = std::size_t(at - begin);
  return true;
}

}  // namespace microcap
