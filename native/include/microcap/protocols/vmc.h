// SPDX-License-Identifier: GPL-3.0-or-later
// VMC (Virtual Motion Capture protocol) over OSC 1.0, as a pose source: a performer program
// (VSeeFace, Warudo, SlimeVR's server, phone mocap apps) sends its solved humanoid to a
// receiver's UDP port 39539 (../shared/reference/protocols.md has the facts this follows).
//
// OSC 1.0: a packet is a message or a bundle. A message is an address ("/VMC/Ext/Bone/Pos"),
// a type tag string (",sfffffff") and the arguments, every string NUL-terminated and padded with
// NULs to a multiple of 4 bytes, numbers big-endian 32-bit (i, f; h, d, t are 64-bit; b a blob
// of i32 size then the bytes, padded). A bundle is "#bundle\0", an 8-byte time tag, then elements,
// each an i32 size (a multiple of 4) and a message or a bundle of that size; bundles nest.
//
// Read (each a pose sample, sample.h kPose | kPosition, bone as pose_skeletons.h's Unity table):
//   /VMC/Ext/Bone/Pos ,sfffffff   Unity HumanBodyBones name, local position x y z, local
//                                 rotation x y z w (Unity's left-handed frame, turned right-handed
//                                 here: docs/conventions.md "Pose sources")
//   /VMC/Ext/Root/Pos ,sfffffff   the root (6 more floats from v2.1, scale and offset, ignored);
//                                 bone kUnityRootBone whatever name it carries
//   /VMC/Ext/T ,f                 the sender's time, seconds: device_time_s of the packet's bones
//   /VMC/Ext/OK ,i...             loaded (and calibration state, mode, tracking): loaded()
// Other addresses are counted (DecodeStats::other_messages) and ignored. An unknown bone name is
// counted in unknown_bones() and ignored.
//
// One datagram is one packet (UDP keeps the boundaries, nothing else marks them), so feed() takes
// exactly one datagram, like slimevr's. The bones of a packet go out when the packet ends, each
// stamped with the packet's /VMC/Ext/T (or the last one heard) and numbered by the packet (the
// counter, one per packet that carried bones; VMC has no counter of its own, so not kCounter).
// A broken element costs itself: a message with the wrong type tags or truncated arguments is
// `malformed`, a bundle element whose size is not a multiple of 4 or overruns its bundle is
// `bad_length` (and ends that bundle, keeping the elements before it), a packet that is neither
// a message nor a bundle is `garbage`, a rotation that is not finite or zero or a position that
// is not finite `bad_orientation`. DecodeStats::last_problem says the last in words.
//
// Our own decoder rather than liblo's: liblo can be fed bytes (lo_server_dispatch_data) and so
// fuzzed, but it allocates a message and its arguments for every OSC message (a frame is ~60),
// drops what it cannot parse without saying which element or why, and would be the one C library
// the protocols stage links. VMC needs four addresses and three type tag strings; the decoder is
// allocates nothing for a good packet and counts every drop by reason in the Decoder way.
// liblo stays the independent peer the tests send with (tests/python/test_vmc.py).
#pragma once

#include <array>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "microcap/protocols/decoder.h"
#include "microcap/protocols/pose_skeletons.h"

namespace microcap::vmc {

constexpr int kReceiverPort = 39539;
constexpr int kMaxBundleDepth = 8;  // deeper nesting is malformed (no sender nests more than 2)

class VmcDecoder final : public Decoder {
 public:
  static constexpr const char* kName = "vmc";
  VmcDecoder();
  void feed(std::span<const std::uint8_t> datagram, SampleSink& sink) override;
  const char* protocol() const override { return kName; }

  std::uint64_t unknown_bones() const { return unknown_bones_; }
  // /VMC/Ext/OK's first argument: 1 once the sender says its avatar is loaded; -1 until it says.
  int loaded() const { return loaded_; }

 private:
  struct Reader;
  void packet(std::span<const std::uint8_t> bytes, int depth, SampleSink& sink);
  void message(std::span<const std::uint8_t> bytes, SampleSink& sink);
  void problem(SampleSink& sink, DropReason reason, std::size_t bytes, std::string what);

  std::vector<SensorSample> pending_;  // this packet's bones, sent when it ends
  double time_s_ = 0.0;
  bool has_time_ = false;
  std::uint64_t packets_with_bones_ = 0;
  std::uint64_t unknown_bones_ = 0;
  int loaded_ = -1;
};

}  // namespace microcap::vmc
