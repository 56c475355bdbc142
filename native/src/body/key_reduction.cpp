// SPDX-License-Identifier: GPL-3.0-or-later
#include "microcap/body/key_reduction.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace microcap {
namespace {

inline double dot4(const double a[4], const double b[4]) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
}

}  // namespace

// Rotations must be unit to this (squared norm): the caller normalises them, so that the job and
// the numpy reference work on the very same values.
constexpr double kUnitTolerance = 1e-6;

bool KeyReductionJob::Validate(std::string* why) const {
  auto fail = [why](std::string message) {
    if (why) *why = std::move(message);
    return false;
  };
  if (rotations.size() % 4 != 0) {
    return fail("KeyReductionJob: rotations: expected 4 values per key, got " +
                std::to_string(rotations.size()) + " values");
  }
  const std::size_t keys = rotations.size() / 4;
  if (!locations.empty() && locations.size() != 3 * keys) {
    return fail("KeyReductionJob: locations: expected " + std::to_string(3 * keys) + " values (" +
                std::to_string(keys) + " keys x 3) or none, got " +
                std::to_string(locations.size()));
  }
  if (keep.size() != keys) {
    return fail("KeyReductionJob: keep: expected " + std::to_string(keys) + ", got " +
                std::to_string(keep.size()));
  }
  if (!(max_error_rad > 0.0 && std::isfinite(max_error_rad))) {
    return fail("KeyReductionJob: max_error_rad must be a positive number, got " +
                std::to_string(max_error_rad));
  }
  if (!locations.empty() && !(max_error_location >= 0.0 && std::isfinite(max_error_location))) {
    return fail("KeyReductionJob: max_error_location must be a number >= 0, got " +
                std::to_string(max_error_location));
  }
  return true;
}

bool KeyReductionJob::Run(std::string* why, std::size_t* kept) const {
  if (!Validate(why)) return false;
  const std::size_t keys = keep.size();
  std::fill(keep.begin(), keep.end(), std::uint8_t(keys <= 2));
  if (kept) *kept = keys <= 2 ? keys : 0;
  if (keys <= 2) return true;
  for (std::size_t k = 0; k < keys; ++k) {
    const double* q = &rotations[4 * k];
    const double n2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    if (!(std::fabs(n2 - 1.0) <= kUnitTolerance)) {
      if (why) {
        *why = "KeyReductionJob: rotation of key " + std::to_string(k) +
               " is not a unit quaternion (squared norm " + std::to_string(n2) + ")";
      }
      return false;
    }
  }
  const bool with_locations = !locations.empty();
  for (std::size_t k = 0; with_locations && k < 3 * keys; ++k) {
    if (!std::isfinite(locations[k])) {
      if (why) *why = "KeyReductionJob: location of key " + std::to_string(k / 3) + " is not finite";
      return false;
    }
  }
  const double half = std::cos(max_error_rad / 2.0);
  const double cos2_tol = half * half;  // the rotation-only error exceeds 1 where the angle does
  const double location_bound = std::max(max_error_location, 1e-12);
  const double* p = locations.data();
  keep[0] = keep[keys - 1] = 1;
  // Segment [i, j] between consecutive kept keys, left to right: split at its worst frame until
  // it is within the bound, then move on to the next. Each split only shortens [i, j].
  std::size_t i = 0;
  while (i + 1 < keys) {
    std::size_t j = i + 1;
    while (!keep[j]) ++j;
    if (j - i < 2) {
      i = j;
      continue;
    }
    const double* qi = &rotations[4 * i];
    const double* qj = &rotations[4 * j];
    double lerp[4];
    const double span = double(j - i);
    double worst = -std::numeric_limits<double>::infinity();
    std::size_t at = i + 1;
    for (std::size_t k = i + 1; k < j; ++k) {
      const double u = double(k - i) / span;
      for (int c = 0; c < 4; ++c) lerp[c] = qi[c] * (1.0 - u) + qj[c] * u;
      const double* qk = &rotations[4 * k];
      double err;
      if (!with_locations) {
        const double d = dot4(lerp, qk);
        err = cos2_tol / std::max(d * d / dot4(lerp, lerp), 1e-300);
      } else {
        // As qmath.angle: both normalised (q_k again, as the reference does).
        const double nl = std::sqrt(dot4(lerp, lerp)), nk = std::sqrt(dot4(qk, qk));
        double ln[4], un[4];
        for (int c = 0; c < 4; ++c) ln[c] = lerp[c] / nl, un[c] = qk[c] / nk;
        const double d = std::fabs(dot4(ln, un));
        err = 2.0 * std::acos(std::clamp(d, 0.0, 1.0)) / max_error_rad;
        double dist2 = 0.0;
        for (int c = 0; c < 3; ++c) {
          const double lp = p[3 * i + c] * (1.0 - u) + p[3 * j + c] * u;
          dist2 += (lp - p[3 * k + c]) * (lp - p[3 * k + c]);
        }
        err = std::max(err, std::sqrt(dist2) / location_bound);
      }
      if (err > worst) {
        worst = err;
        at = k;
      }
    }
    if (worst > 1.0) {
      keep[at] = 1;
    } else {
      i = j;
    }
  }
  if (kept) *kept = std::size_t(std::count(keep.begin(), keep.end(), std::uint8_t(1)));
  return true;
}

}  // namespace microcap
