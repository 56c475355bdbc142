// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core's sources: the protocols and their decoders, Source (a transport read on its own
// thread), and device discovery (list_devices, scan_devices).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "bind_support.h"
#include "microcap/io/devices.h"
#include "microcap/io/source.h"
#include "microcap/protocols/microcap.h"
#include "microcap/protocols/registry.h"

namespace py = pybind11;
using namespace microcap;
using namespace microcap::bind;

namespace {

// Samples as a struct of numpy arrays, gathered while the decoder runs without the GIL.
class SampleColumns final : public SampleSink {
 public:
  void on_sample(const SensorSample& s) override { samples_.push_back(s); }

  py::dict take() {
    const auto n = py::ssize_t(samples_.size());
    py::array_t<std::uint32_t> sensor(n), fields(n), status(n);
    py::array_t<std::uint64_t> counter(n);
    py::array_t<double> time(n);
    py::array_t<std::int64_t> arrival(n), sequence(n);
    FloatArray orientation({n, py::ssize_t(4)}), acceleration({n, py::ssize_t(3)}),
        rate({n, py::ssize_t(3)}), position({n, py::ssize_t(3)});
    for (py::ssize_t i = 0; i < n; ++i) {
      const SensorSample& s = samples_[std::size_t(i)];
      sensor.mutable_at(i) = s.sensor_id;
      fields.mutable_at(i) = s.fields;
      status.mutable_at(i) = s.status;
      counter.mutable_at(i) = s.counter;
      time.mutable_at(i) = s.device_time_s;
      arrival.mutable_at(i) = s.arrival_ns;
      sequence.mutable_at(i) = s.sequence;
      quats(orientation)[i] = s.orientation;
      vecs(acceleration)[i] = s.acceleration;
      vecs(rate)[i] = s.angular_rate;
      vecs(position)[i] = s.position;
    }
    samples_.clear();
    py::dict d;
    d["sensor_id"] = sensor;
    d["counter"] = counter;
    d["device_time_s"] = time;
    d["arrival_ns"] = arrival;
    d["orientation"] = orientation;
    d["acceleration"] = acceleration;
    d["angular_rate"] = rate;
    d["position"] = position;  // a pose source's bone (fields kPose | kPosition)
    d["status"] = status;
    d["fields"] = fields;
    d["sequence"] = sequence;
    return d;
  }

 private:
  std::vector<SensorSample> samples_;
};

py::dict stats_dict(const DecodeStats& st) {
  py::dict d;
  d["bytes"] = st.bytes;
  d["frames"] = st.frames;
  d["samples"] = st.samples;
  d["other_messages"] = st.other_messages;
  d["garbage_bytes"] = st.garbage_bytes;
  d["last_problem"] = std::string(st.problem());
  py::dict dropped;
  for (std::size_t r = 0; r < st.dropped.size(); ++r) dropped[to_string(DropReason(r))] = st.dropped[r];
  d["dropped"] = dropped;
  return d;
}

py::dict status_dict(const SourceStatus& st) {
  py::dict d;
  d["state"] = to_string(st.state);
  d["message"] = st.message;
  d["decode"] = stats_dict(st.decode);
  d["missed_by_consumer"] = st.missed_by_consumer;
  d["packets_missed_by_consumer"] = st.packets_missed_by_consumer;
  d["packet_bytes_missed_by_consumer"] = st.packet_bytes_missed_by_consumer;
  const auto now = std::chrono::steady_clock::now().time_since_epoch();
  const std::int64_t now_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(now).count();
  py::list sensors;
  for (const SensorStats& s : st.sensors) {
    py::dict x;
    x["sensor_id"] = s.sensor_id;
    x["samples"] = s.samples;
    x["missing"] = s.missing;
    x["duplicates"] = s.duplicates;
    x["late"] = s.late;
    x["restarts"] = s.restarts;
    x["rate_hz"] = s.rate_hz;
    x["jitter_ms"] = s.jitter_ms;
    x["age_s"] = s.samples ? double(now_ns - s.last_arrival_ns) * 1e-9 : -1.0;
    sensors.append(x);
  }
  d["sensors"] = sensors;
  // The devices keeping a connection (SlimeVR trackers): each with its sensors (their ids as
  // "sensors" has them), ages in seconds against now (-1 for never) and NaN as None.
  const auto age_s = [&](std::int64_t at_ns) { return at_ns ? double(now_ns - at_ns) * 1e-9 : -1.0; };
  const auto known = [](float v) -> py::object {
    return std::isfinite(v) ? py::object(py::float_(v)) : py::object(py::none());
  };
  py::list connections;
  for (const PeerStatus& p : st.peers) {
    py::dict x;
    x["origin"] = p.origin;
    py::list ids;
    for (const SensorStats& s : st.sensors) {
      if (s.sensor_id >> 8 == p.origin) ids.append(s.sensor_id);
    }
    x["sensor_ids"] = ids;
    x["connected"] = p.connected;
    x["connects"] = p.connects;
    x["reconnects"] = p.connects ? p.connects - 1 : 0;
    x["connected_age_s"] = age_s(p.connected_ns);
    x["last_heard_age_s"] = age_s(p.last_heard_ns);
    x["battery_voltage"] = known(p.battery_voltage);
    x["battery_level"] = known(p.battery_level);
    x["firmware"] = p.firmware;
    x["firmware_build"] = p.firmware_build;
    x["mac"] = p.mac;
    x["board"] = p.board;
    x["mcu"] = p.mcu;
    x["imu"] = p.imu;
    x["features_answered"] = p.features_answered;
    x["sensors_acknowledged"] = p.sensors_acknowledged;
    x["ping_ms"] = p.ping_ms >= 0 ? py::object(py::float_(p.ping_ms)) : py::object(py::none());
    x["messages_sent"] = p.messages_sent;
    connections.append(x);
  }
  d["connections"] = connections;
  return d;
}

// The arrays share the drained vectors' memory (one owner keeps them alive), so draining costs no
// copy beyond the one out of the ring.
template <typename T>
py::array_t<T> owned_column(std::vector<T>& column, const py::capsule& owner) {
  return py::array_t<T>({py::ssize_t(column.size())}, column.data(), owner);
}

py::dict packets_dict(std::unique_ptr<RawPackets> packets) {
  RawPackets* p = packets.release();
  const py::capsule owner(p, [](void* q) { delete static_cast<RawPackets*>(q); });
  py::dict d;
  d["bytes"] = owned_column(p->bytes, owner);
  d["offsets"] = owned_column(p->offsets, owner);
  d["arrival_ns"] = owned_column(p->arrival_ns, owner);
  d["origin"] = owned_column(p->origin, owner);
  return d;
}

struct PyDecoder {
  std::unique_ptr<Decoder> decoder;
  SampleColumns columns;
  // feed() runs without the GIL; a decoder is not for two threads at once, so they take turns.
  std::unique_ptr<std::mutex> busy = std::make_unique<std::mutex>();
};

void bind_decoders(py::module_& m) {
  m.def("protocols", [] {
    py::dict d;
    for (const ProtocolInfo& p : protocols()) d[p.name] = p.description;
    return d;
  }, "The protocols MicroCap decodes: {name: description}.");

  m.def("encode_microcap_frame", [](std::uint32_t counter, std::uint64_t time_us,
                                    const py::array_t<std::uint32_t, py::array::c_style | py::array::forcecast>& ids,
                                    const FloatArray& orientations,
                                    const std::optional<FloatArray>& accelerations,
                                    const std::optional<FloatArray>& angular_rates, bool own_heading) {
    const auto n = ids.size();
    check_shape(orientations, "orientations", {n, 4});
    require_finite(orientations, "orientations", 4);
    for (const auto& [values, name] : {std::pair(&accelerations, "accelerations"),
                                       std::pair(&angular_rates, "angular_rates")}) {
      if (!*values) continue;
      check_shape(**values, name, {n, 3});
      require_finite(**values, name, 3);
    }
    std::vector<mcframe::Record> records(static_cast<std::size_t>(n));
    for (py::ssize_t i = 0; i < n; ++i) {
      if (ids.at(i) > 255) throw py::value_error("sensor ids must be 0..255, got " + std::to_string(ids.at(i)));
      mcframe::Record& r = records[std::size_t(i)];
      r.sensor_id = std::uint8_t(ids.at(i));
      r.orientation = quats(orientations, "orientations")[i];
      if (accelerations) r.acceleration = vecs(*accelerations, "accelerations")[i];
      if (angular_rates) r.angular_rate = vecs(*angular_rates, "angular_rates")[i];
      r.own_heading = own_heading;
    }
    const auto frame = mcframe::encode_frame(std::uint16_t(counter), std::uint32_t(time_us), records);
    if (frame.empty()) {
      throw py::value_error("the records do not fit one frame (at most 240 record bytes: 24 Q14 "
                            "sensors, 12 with acceleration and rate) or a value is out of the "
                            "wire's range (acceleration ±327 m/s², rate ±3276 °/s), got " +
                            std::to_string(n) + " sensors");
    }
    return py::bytes(reinterpret_cast<const char*>(frame.data()), frame.size());
  }, py::arg("counter"), py::arg("time_us"), py::arg("sensor_ids"), py::arg("orientations"),
     py::arg("accelerations") = py::none(), py::arg("angular_rates") = py::none(),
     py::arg("own_heading") = false,
     "One MicroCap frame (docs/protocol.md): counter and time wrap as the protocol says; "
     "orientations (N, 4) x y z w in Q14; accelerations (N, 3) m/s² and angular_rates (N, 3) "
     "rad/s, sensor frame, when given; own_heading sets every record's own-heading flag.");

  py::class_<PyDecoder>(m, "Decoder",
      "An incremental decoder: feed() bytes in any chunks, get the samples they complete.")
      .def(py::init([](const std::string& protocol) {
        std::string error;
        auto d = make_decoder(protocol, &error);
        if (!d) throw py::value_error(error);
        return PyDecoder{std::move(d), {}};
      }), py::arg("protocol"))
      .def("feed", [](PyDecoder& self, const py::buffer& data) {
        const py::buffer_info info = data.request();
        if (info.ndim != 1 || info.itemsize != 1 || info.strides[0] != 1) {
          throw py::value_error("data: expected contiguous bytes (bytes, bytearray, memoryview "
                                "or a 1-D uint8 array)");
        }
        const std::span<const std::uint8_t> bytes(static_cast<const std::uint8_t*>(info.ptr),
                                                  std::size_t(info.size));
        {
          py::gil_scoped_release release;
          const std::lock_guard lock(*self.busy);
          self.decoder->feed(bytes, self.columns);
        }
        return self.columns.take();
      }, py::arg("data"),
         "Decodes `data`; returns the completed samples as arrays: sensor_id, counter, "
         "device_time_s, orientation (N, 4) x y z w, acceleration, angular_rate, status, fields.")
      .def_property_readonly("protocol", [](const PyDecoder& self) { return self.decoder->protocol(); })
      .def_property_readonly("stats", [](const PyDecoder& self) {
        return stats_dict(self.decoder->stats());
      }, "Bytes, frames, samples, other messages and drops by reason so far, and last_problem: "
         "the last drop in words where the decoder says more than its reason.");

  py::class_<Source>(m, "Source",
      "A sensor source named by a URL (udp://HOST:PORT, serial:///dev/tty..., file://PATH, with "
      "?protocol=NAME&baud=N&buffer=N&packets=1), read on its own thread. packets=True (or "
      "?packets=1) also keeps every raw transport read for drain_packets(). keep_late=True (for "
      "recording) delivers through drain() the samples that come after their successor, "
      "'sequence' telling their place, instead of dropping them.")
      .def(py::init([](const std::string& url, bool packets, bool keep_late) {
        std::string error;
        std::unique_ptr<Source> source;
        {
          py::gil_scoped_release release;
          SourceOptions options;
          options.keep_packets = packets;
          options.keep_late = keep_late;
          source = Source::open(url, options, &error);
        }
        if (!source) throw py::value_error(error);
        return source;
      }), py::arg("url"), py::kw_only(), py::arg("packets") = false, py::arg("keep_late") = false)
      .def("latest", [](const Source& self) {
        std::vector<SensorSample> out(Source::kMaxSensors);
        const std::size_t n = self.latest(out);
        SampleColumns columns;
        for (std::size_t i = 0; i < n; ++i) columns.on_sample(out[i]);
        return columns.take();
      }, "The latest sample of each sensor seen so far (never waits for the reader).")
      .def("drain", [](Source& self, std::size_t max) {
        // In growing chunks, so an idle poll does not clear room for `max` samples it never gets.
        std::vector<SensorSample> out;
        std::size_t n = 0;
        {
          py::gil_scoped_release release;
          for (std::size_t chunk = 256; n < max; chunk = std::min<std::size_t>(chunk * 2, 1 << 14)) {
            const std::size_t want = std::min(chunk, max - n);
            out.resize(n + want);
            const std::size_t got = self.drain(std::span(out).subspan(n, want));
            n += got;
            if (got < want) break;
          }
        }
        SampleColumns columns;
        for (std::size_t i = 0; i < n; ++i) columns.on_sample(out[i]);
        return columns.take();
      }, py::arg("max") = std::size_t(1) << 16,
         "Every sample since the previous call, oldest first (at most `max`). 'sequence' is each "
         "sensor's counter unwrapped (the order a late sample belongs in with keep_late).")
      .def("drain_packets", [](Source& self, std::size_t max) {
        auto packets = std::make_unique<RawPackets>();
        {
          py::gil_scoped_release release;
          self.drain_packets(*packets, max);
        }
        return packets_dict(std::move(packets));
      }, py::arg("max") = std::size_t(1) << 16,
         "The raw transport reads since the previous call, oldest first (at most `max`): "
         "{'bytes': uint8 array of the payloads back to back, 'offsets': uint64 (N + 1,) (packet "
         "i is bytes[offsets[i]:offsets[i + 1]]), 'arrival_ns': int64 (N,), 'origin': uint32 "
         "(N,) the UDP sender}. Empty unless the source keeps packets.")
      .def_property_readonly("keeps_packets", &Source::keeps_packets)
      .def("wait", [](Source& self, double timeout_s) {
        if (!(timeout_s >= 0.0)) throw py::value_error("wait: timeout_s must be >= 0");
        py::gil_scoped_release release;
        return self.wait(int(std::min(timeout_s, 3600.0) * 1000.0 + 0.5));
      }, py::arg("timeout_s"),
         "Blocks (without the GIL) until samples or packets were delivered or the state changed "
         "since the previous call, or timeout_s passed; True if something came. For one waiter.")
      .def("status", [](const Source& self) { return status_dict(self.status()); },
           "State, decoder statistics, per-sensor rate, missing, duplicates, late, jitter, age, and "
           "'connections': the devices that keep one with the source (SlimeVR trackers), each "
           "{origin, sensor_ids, connected, connects, reconnects, connected_age_s (since the last "
           "(re)connection), last_heard_age_s, battery_voltage, battery_level (0..1; None until "
           "reported), firmware, firmware_build, mac, board, mcu, imu (the protocol's numbers, -1 "
           "unknown), features_answered, sensors_acknowledged, ping_ms, messages_sent}.")
      .def_property_readonly("local_port", &Source::local_port)
      .def_property_readonly("url", [](const Source& self) { return self.url().text; })
      .def_property_readonly("protocol", &Source::protocol)
      .def("close", [](Source& self) {
        py::gil_scoped_release release;
        self.close();
      }, "Stops the reader thread. Also done when the object goes away.")
      .def("__enter__", [](Source& self) -> Source& { return self; }, py::return_value_policy::reference)
      .def("__exit__", [](Source& self, py::args) {
        py::gil_scoped_release release;
        self.close();
      });
}

// ---- Device discovery ---------------------------------------------------------------------

py::dict to_dict(const microcap::DeviceInfo& d) {
  py::dict out;
  out["kind"] = d.kind;
  out["vid"] = d.vid;
  out["pid"] = d.pid;
  out["manufacturer"] = d.manufacturer;
  out["product"] = d.product;
  out["serial"] = d.serial;
  out["path"] = d.path;
  out["description"] = d.description;
  out["url"] = d.url;
  return out;
}

py::list to_list(const std::vector<microcap::DeviceInfo>& devices) {
  py::list out;
  for (const auto& d : devices) out.append(to_dict(d));
  return out;
}

void bind_devices(py::module_& m) {
  m.def(
      "list_devices",
      [] {
        std::vector<microcap::DeviceInfo> devices;
        {
          py::gil_scoped_release release;
          devices = microcap::list_devices(nullptr);
        }
        return to_list(devices);
      },
      "Attached devices that look like supported sensors: USB devices of known vendors (Xsens, "
      "USB-serial bridges, Espressif, RP2040), HID sensors (usage page 0x20) and serial ports "
      "(/dev/ttyUSB*, /dev/ttyACM*). A list of dicts with kind ('usb', 'hid', 'serial'), vid, pid, "
      "manufacturer, product, serial, path, description and url (a source URL to try, or '').");
  m.def(
      "scan_devices",
      [] {
        microcap::DeviceScan scan;
        {
          py::gil_scoped_release release;
          scan = microcap::scan_devices();
        }
        py::dict out;
        out["devices"] = to_list(scan.devices);
        out["usb_devices_seen"] = scan.usb_devices_seen;
        out["hid_devices_seen"] = scan.hid_devices_seen;
        py::list warnings;
        std::size_t start = 0;
        while (start < scan.warnings.size()) {
          const std::size_t end = std::min(scan.warnings.find('\n', start), scan.warnings.size());
          warnings.append(scan.warnings.substr(start, end - start));
          start = end + 1;
        }
        out["warnings"] = warnings;
        return out;
      },
      "list_devices() with what the scan saw: {'devices': [...], 'usb_devices_seen': N, "
      "'hid_devices_seen': N, 'warnings': [lines about what could not be scanned]}.");
}

}  // namespace

void microcap::bind::bind_source(py::module_& m) {
  bind_decoders(m);
  bind_devices(m);
}
