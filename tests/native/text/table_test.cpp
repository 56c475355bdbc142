// SPDX-License-Identifier: GPL-3.0-or-later
// TextTableJob: every number byte for byte what snprintf writes, labels and separators in place,
// rows stopped whole when out is full (and resumed), bad input refused by name, no allocation.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "allocation_counter.h"
#include "microcap/text/table.h"

namespace {

using microcap::TextColumn;
using microcap::TextTableJob;

std::string printf_row(const char* format, double v) {
  char buffer[512];
  std::snprintf(buffer, sizeof buffer, format, v);
  return buffer;
}

// Values of every kind: tiny, huge, negative zero, halfway cases, integers, random.
std::vector<double> awkward_values() {
  std::vector<double> v = {0.0, -0.0, 1.0, -1.0, 0.5, 1e-7, -1e-7, 4.9999995e-7, 0.0000005,
                           123456.0000005, 1e20, -3.25e-12, 2.5, 0.125, 1e-300, 179.9999999,
                           -359.99999949999, 6.02214076e23, 65536.0};
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-720.0, 720.0);
  std::uniform_real_distribution<double> e(-12.0, 12.0);
  for (int i = 0; i < 2000; ++i) v.push_back(u(rng));
  for (int i = 0; i < 2000; ++i) v.push_back(std::pow(10.0, e(rng)) * (i % 2 ? -1 : 1));
  for (int i = 0; i < 200; ++i) v.push_back(float(u(rng)));  // float32 values widened
  // Next to the halves of the 6th and 9th decimal (printf rounds the exact binary value), and
  // whole numbers of millionths, where a quick "v * 10^6 rounded" could go wrong.
  std::uniform_int_distribution<long> k(-400000000, 400000000);
  for (int i = 0; i < 3000; ++i) {
    const double half = (double(k(rng)) + 0.5) / 1e6;
    v.push_back(half);
    v.push_back(std::nextafter(half, 1e9));
    v.push_back(std::nextafter(half, -1e9));
    v.push_back(double(k(rng)) / 1e6);
    v.push_back((double(k(rng) % 1000) + 0.5) / 1e9);
  }
  // Next to the halves of the 9th significant digit at every exponent %g writes in fixed
  // notation, and to the powers of ten (where rounding carries into one more digit).
  std::uniform_int_distribution<long> m(100000000, 999999999);
  for (int e = -6; e <= 10; ++e) {
    for (int i = 0; i < 300; ++i) {
      const double half = (double(m(rng)) + 0.5) * std::pow(10.0, e - 8);
      v.push_back(half);
      v.push_back(std::nextafter(half, 1e300));
      v.push_back(-std::nextafter(half, 0.0));
    }
    const double power = std::pow(10.0, e);
    for (double near : {power, std::nextafter(power, 0.0), std::nextafter(power, 1e300),
                        power * (1 - 4e-10), power * (1 - 6e-10), power * 0.99999999949999}) {
      v.push_back(near);
      v.push_back(-near);
    }
  }
  v.push_back(999999999.9999995);
  v.push_back(-999999999.4999999);
  v.push_back(1e9);
  return v;
}

TEST(TextTable, NumbersAreWhatPrintfWrites) {
  const auto values = awkward_values();
  for (const auto& [kind, precision, format] :
       {std::tuple{TextColumn::Kind::fixed, 6, "%.6f"}, std::tuple{TextColumn::Kind::general, 9, "%.9g"},
        std::tuple{TextColumn::Kind::fixed, 0, "%.0f"}, std::tuple{TextColumn::Kind::general, 17, "%.17g"},
        std::tuple{TextColumn::Kind::fixed, 9, "%.9f"}, std::tuple{TextColumn::Kind::fixed, 3, "%.3f"},
        std::tuple{TextColumn::Kind::general, 1, "%.1g"}, std::tuple{TextColumn::Kind::general, 0, "%.0g"},
        std::tuple{TextColumn::Kind::general, 6, "%.6g"}, std::tuple{TextColumn::Kind::general, 15, "%.15g"}}) {
    const TextColumn column{kind, precision};
    std::string expected;
    for (double v : values) expected += printf_row(format, v) + "\n";
    std::vector<char> out(expected.size() + 64);
    std::size_t rows = 0, bytes = 0;
    std::string why;
    ASSERT_TRUE((TextTableJob{values.size(), values, {&column, 1}, {}, ' ', 0, out}.Run(&rows, &bytes, &why))) << why;
    EXPECT_EQ(rows, values.size());
    EXPECT_EQ(std::string(out.data(), bytes), expected) << format;
  }
}

TEST(TextTable, LabelsSeparatorsAndResumingWhenOutIsFull) {
  const std::vector<double> values = {0, 0.5, 1.25, 0, -2.0, 3.0, 1, 0.5, 7.0, 1, -0.0, 1e-9};
  const TextColumn columns[4] = {{TextColumn::Kind::fixed, 0}, {TextColumn::Kind::fixed, 6},
                                 {TextColumn::Kind::label, 0}, {TextColumn::Kind::general, 9}};
  const std::string_view labels[2] = {"hip", "knee"};
  const std::string expected =
      "0,0.500000,hip,1.25\n0,-2.000000,knee,3\n1,0.500000,hip,7\n1,-0.000000,knee,1e-09\n";
  // Room for two and a half rows: two rows, then the rest from row 2.
  std::vector<char> out(50);
  TextTableJob job{4, values, columns, labels, ',', 0, out};
  std::size_t rows = 0, bytes = 0;
  ASSERT_TRUE(job.Run(&rows, &bytes));
  EXPECT_EQ(rows, 2u);
  std::string text(out.data(), bytes);
  job.first_row = 2;
  ASSERT_TRUE(job.Run(&rows, &bytes));
  EXPECT_EQ(rows, 2u);
  text.append(out.data(), bytes);
  EXPECT_EQ(text, expected);
  std::vector<char> tiny(5);
  job.first_row = 0;
  job.out = tiny;
  std::string why;
  EXPECT_FALSE(job.Run(&rows, &bytes, &why));
  EXPECT_NE(why.find("row 0 does not fit"), std::string::npos) << why;
}

TEST(TextTable, RefusesBadInputByName) {
  const std::vector<double> values(6, 1.0);
  const TextColumn two[2] = {{TextColumn::Kind::fixed, 6}, {TextColumn::Kind::fixed, 6}};
  const TextColumn labelled[2] = {{TextColumn::Kind::label, 0}, {TextColumn::Kind::fixed, 6}};
  const TextColumn bad[1] = {{TextColumn::Kind::general, 40}};
  std::vector<char> out(256);
  std::string why;
  EXPECT_FALSE((TextTableJob{4, values, two, {}, ' ', 0, out}.Validate(&why)));
  EXPECT_NE(why.find("values: expected 8 (4 rows x 2 numeric columns), got 6"), std::string::npos) << why;
  EXPECT_FALSE((TextTableJob{6, values, labelled, {}, ' ', 0, out}.Validate(&why)));
  EXPECT_NE(why.find("no labels"), std::string::npos) << why;
  EXPECT_FALSE((TextTableJob{6, values, bad, {}, ' ', 0, out}.Validate(&why)));
  EXPECT_NE(why.find("column 0: precision"), std::string::npos) << why;
  EXPECT_FALSE((TextTableJob{3, values, two, {}, ' ', 4, out}.Validate(&why)));
  EXPECT_NE(why.find("first_row 4"), std::string::npos) << why;
}

TEST(TextTable, RunAllocatesNothing) {
  const auto values = awkward_values();
  const TextColumn column{TextColumn::Kind::fixed, 6};
  std::vector<char> out(1 << 20);
  const TextTableJob job{values.size(), values, {&column, 1}, {}, ' ', 0, out};
  const long before = microcap::testing::allocations();
  std::size_t rows = 0, bytes = 0;
  ASSERT_TRUE(job.Run(&rows, &bytes));
  EXPECT_EQ(microcap::testing::allocations(), before);
  EXPECT_EQ(rows, values.size());
}

}  // namespace
