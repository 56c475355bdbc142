// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/text/table.h"

#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>

namespace microcap {
namespace {

constexpr double kPowersOfTen[] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,
                                   1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19};
constexpr std::uint64_t kWholePowersOfTen[] = {1ull, 10ull, 100ull, 1000ull, 10000ull, 100000ull,
                                               1000000ull, 10000000ull, 100000000ull,
                                               1000000000ull, 10000000000ull, 100000000000ull,
                                               1000000000000ull, 10000000000000ull,
                                               100000000000000ull, 1000000000000000ull};

// |v| * 10^precision rounded to an integer the way printf rounds |v|'s exact value, where that
// is provably so: the product carries at most half an ulp of error, so its rounding is printf's
// unless it lies within a few ulps of a half. false there, and where the product is too large.
bool scaled_digits(double magnitude, int precision, std::uint64_t* n) {
  if (precision > 15) return false;
  const double scaled = magnitude * kPowersOfTen[precision];
  if (!(scaled < 4e15)) return false;
  const double whole = std::floor(scaled);
  const double fraction = scaled - whole;
  if (std::fabs(fraction - 0.5) <= 8e-16 * scaled + 1e-300) return false;
  *n = std::uint64_t(whole) + (fraction > 0.5 ? 1 : 0);
  return true;
}

// n / 10^precision as "whole.fraction" (precision digits; trailing zeros and a bare point dropped
// when trim), after a '-' for negative v.
char* write_scaled(char* p, char* end, bool negative, std::uint64_t n, int precision, bool trim) {
  if (end - p < 40) return nullptr;
  if (negative) *p++ = '-';
  const std::uint64_t scale = kWholePowersOfTen[precision];
  p = std::to_chars(p, end, n / scale).ptr;
  std::uint64_t digits = n % scale;
  int count = precision;
  if (trim) {
    while (count > 0 && digits % 10 == 0) digits /= 10, --count;
  }
  if (count > 0) {
    *p++ = '.';
    for (int i = count - 1; i >= 0; --i) {
      p[i] = char('0' + digits % 10);
      digits /= 10;
    }
    p += count;
  }
  return p;
}

// "%.<precision>f" the quick way (scaled_digits); nullptr where std::to_chars must do it exactly.
char* fixed_fast(char* p, char* end, double v, int precision) {
  std::uint64_t n = 0;
  if (!(std::fabs(v) < 1e15) || !scaled_digits(std::fabs(v), precision, &n)) return nullptr;
  return write_scaled(p, end, std::signbit(v), n, precision, false);
}

// "%.<precision>g" the quick way where it is fixed notation: P significant digits, X the exponent
// the value has once rounded to them, printed as "%.<P - 1 - X>f" without trailing zeros when
// -4 <= X < P. Zero, exponent notation and the doubtful roundings go to std::to_chars.
char* general_fast(char* p, char* end, double v, int precision) {
  const int digits = precision == 0 ? 1 : precision;
  const double magnitude = std::fabs(v);
  if (digits > 15 || !(magnitude >= 1e-4 && magnitude < 1e15)) return nullptr;
  // The decimal exponent by comparison (a log10 cost more than the rest): a guess the loop
  // below corrects by the digits the rounding gives.
  int x = -4;
  while (x < 14 && magnitude >= kPowersOfTen[x + 5] * 1e-4) ++x;
  for (int tries = 0; tries < 3; ++tries) {
    const int decimals = digits - 1 - x;
    if (x < -4 || x >= digits || decimals > 15) return nullptr;
    std::uint64_t n = 0;
    if (!scaled_digits(magnitude, decimals, &n)) return nullptr;
    if (n >= kWholePowersOfTen[digits]) {
      ++x;  // rounding carried into one more digit (or log10 said one too few)
    } else if (n < kWholePowersOfTen[digits - 1]) {
      --x;  // log10 said one too many
    } else {
      return write_scaled(p, end, std::signbit(v), n, decimals, true);
    }
  }
  return nullptr;
}

}  // namespace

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
      const double value = *v++;
      if (char* q = col.kind == TextColumn::Kind::fixed ? fixed_fast(p, end, value, col.precision)
                                                         : general_fast(p, end, value, col.precision)) {
        p = q;
        continue;
      }
      const auto format = col.kind == TextColumn::Kind::fixed ? std::chars_format::fixed
                                                              : std::chars_format::general;
      const auto result = std::to_chars(p, end, value, format, col.precision);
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
