// SPDX-License-Identifier: GPL-3.0-or-later
// Keyframe reduction of one bone's sampled curves: the fewest keys such that linear interpolation
// between them stays within an error bound of every sample (the add-on's bake, reduce_error_deg).
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

namespace microcap {

// Recursive subdivision at the worst frame: keys 0 and K-1 are kept; a segment [i, j] whose worst
// interior frame k exceeds the bound is split at k (the first such frame at the maximum), and its
// halves are treated the same way. The error at k:
//   - rotations only: the angle between q_k and the normalised linear interpolation
//     lerp = q_i (1 - u) + q_j u, u = (k - i) / (j - i), ranked by the factor
//     cos^2(tol / 2) / ((lerp . q_k)^2 / |lerp|^2), which exceeds 1 exactly where the angle does;
//   - with locations: max(angle / tol, |lerp_p - p_k| / max_error_location).
// Quaternions are any fixed component order (the error only takes dot products), unit (squared
// norm within 1e-6; the caller normalises, microcap.keyframes does) and hemisphere-continuous.
// Segments are done left to right in place, so Run() needs no stack and allocates nothing:
// `keep` is the output.
struct KeyReductionJob {
  std::span<const double> rotations;  // key_count * 4, unit
  std::span<const double> locations;  // key_count * 3, or empty for none
  double max_error_rad = 0.0;         // > 0
  double max_error_location = 1e-3;   // > 0 when there are locations
  std::span<std::uint8_t> keep;       // key_count: 1 where a key is kept

  bool Validate(std::string* why = nullptr) const;
  // Validates, then fills keep; returns false (why set) on invalid input or a rotation that is
  // not unit (or not finite), naming its key. Returns the kept count through kept when given.
  bool Run(std::string* why = nullptr, std::size_t* kept = nullptr) const;
};

}  // namespace microcap
