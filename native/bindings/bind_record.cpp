// SPDX-License-Identifier: GPL-3.0-or-later
// microcap._core's native take writer and recorder (microcap/take/take_writer.h, recorder.h) for
// microcap.record: the recorder's loop runs on its own thread without the GIL, so no sample
// becomes a Python object. The writer also takes Source.drain()'s arrays, for the test that
// compares its takes with the Python TakeWriter's.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "bind_support.h"
#include "microcap/io/source.h"
#include "microcap/take/recorder.h"
#include "microcap/take/take_writer.h"

namespace py = pybind11;
using namespace microcap;
using namespace microcap::bind;

namespace {

template <typename T>
using Column = py::array_t<T, py::array::c_style | py::array::forcecast>;

// The arrays of Source.drain() (or Decoder.feed(); 'sequence' may be absent) as samples, every
// column checked against sensor_id's length.
std::vector<SensorSample> samples_from(const py::dict& d) {
  const auto get = [&](const char* key) -> py::object {
    if (!d.contains(key)) throw py::value_error(std::string("samples: no '") + key + "' column");
    return d[key];
  };
  const auto sensor = Column<std::uint32_t>::ensure(get("sensor_id"));
  const py::ssize_t n = sensor.size();
  const auto fields = Column<std::uint32_t>::ensure(get("fields"));
  const auto counter = Column<std::uint64_t>::ensure(get("counter"));
  const auto time = Column<double>::ensure(get("device_time_s"));
  const auto arrival = Column<std::int64_t>::ensure(get("arrival_ns"));
  const auto status = Column<std::uint32_t>::ensure(get("status"));
  auto sequence = d.contains("sequence") ? Column<std::int64_t>::ensure(d["sequence"])
                                               : Column<std::int64_t>(n);
  if (!d.contains("sequence")) std::fill_n(sequence.mutable_data(), n, 0);
  const FloatArray q = FloatArray::ensure(get("orientation"));
  const FloatArray a = FloatArray::ensure(get("acceleration"));
  const FloatArray g = FloatArray::ensure(get("angular_rate"));
  for (const auto& [column, name] : {std::pair<const py::array*, const char*>(&fields, "fields"),
                                     {&counter, "counter"}, {&time, "device_time_s"},
                                     {&arrival, "arrival_ns"}, {&status, "status"}, {&sequence, "sequence"}}) {
    if (!*column) throw py::value_error(std::string("samples: '") + name + "' is not numeric");
    check_shape(*column, name, {n});
  }
  if (!q || !a || !g) throw py::value_error("samples: orientation, acceleration and angular_rate must be numeric");
  check_shape(q, "orientation", {n, 4});
  check_shape(a, "acceleration", {n, 3});
  check_shape(g, "angular_rate", {n, 3});
  const Quat* qs = quats(q, "orientation");
  const Vec3 *as = vecs(a, "acceleration"), *gs = vecs(g, "angular_rate");
  std::vector<SensorSample> out(static_cast<std::size_t>(n));
  for (py::ssize_t i = 0; i < n; ++i) {
    SensorSample& s = out[std::size_t(i)];
    s.sensor_id = sensor.data()[i];
    s.fields = fields.data()[i];
    s.counter = counter.data()[i];
    s.device_time_s = time.data()[i];
    s.arrival_ns = arrival.data()[i];
    s.status = status.data()[i];
    s.sequence = sequence.data()[i];
    s.orientation = qs[i];
    s.acceleration = as[i];
    s.angular_rate = gs[i];
  }
  return out;
}

// Back to the columns Source.drain() gives (sensor_id, counter, ..., sequence).
py::dict columns_of(const std::vector<SensorSample>& samples) {
  const auto n = py::ssize_t(samples.size());
  py::array_t<std::uint32_t> sensor(n);
  py::array_t<std::int64_t> sequence(n), arrival(n);
  for (py::ssize_t i = 0; i < n; ++i) {
    sensor.mutable_at(i) = samples[std::size_t(i)].sensor_id;
    sequence.mutable_at(i) = samples[std::size_t(i)].sequence;
    arrival.mutable_at(i) = samples[std::size_t(i)].arrival_ns;
  }
  py::dict d;
  d["sensor_id"] = sensor;
  d["sequence"] = sequence;
  d["arrival_ns"] = arrival;
  return d;
}

void check(bool ok, const std::string& error) {
  if (!ok) throw py::value_error(error);
}

// call(&error) without the GIL; ValueError with its error when it returns false.
template <typename Call>
void without_gil(Call&& call) {
  std::string error;
  bool ok;
  {
    py::gil_scoped_release release;
    ok = call(&error);
  }
  check(ok, error);
}

// A Recorder keeps its Source and writer alive: Python may drop its own names for them.
struct PyRecorder {
  py::object source, writer;
  std::unique_ptr<Recorder> recorder;
};

}  // namespace

void microcap::bind::bind_record(py::module_& m) {
  m.attr("TAKE_SCHEMA") = kTakeSchema;

  py::class_<TakeWriter>(m, "NativeTakeWriter",
      "The native take writer (microcap.take.native_writer makes one): the Python TakeWriter's "
      "rows and 100 ms transactions. Errors raise ValueError naming the file.")
      .def("add_source", [](TakeWriter& w, const std::string& url, const std::string& protocol) {
        std::string error;
        const std::int64_t id = w.add_source(url, protocol, &error);
        check(id >= 0, error);
        return id;
      }, py::arg("url"), py::arg("protocol"))
      .def("label_sensor", [](TakeWriter& w, std::int64_t source_id, std::int64_t key,
                              std::optional<std::string> name, std::optional<std::string> segment) {
        std::string error;
        check(w.label_sensor(source_id, key, name, segment, &error), error);
      }, py::arg("source_id"), py::arg("key"), py::arg("name") = py::none(), py::arg("segment") = py::none())
      .def("append", [](TakeWriter& w, std::int64_t source_id, const py::dict& samples) {
        const std::vector<SensorSample> rows = samples_from(samples);
        without_gil([&](std::string* why) { return w.append(source_id, rows, why); });
      }, py::arg("source_id"), py::arg("samples"), "Appends the arrays of Source.drain().")
      .def("append_packets", [](TakeWriter& w, std::int64_t source_id, const py::dict& packets) {
        const auto bytes = Column<std::uint8_t>::ensure(packets["bytes"]);
        const auto offsets = Column<std::uint64_t>::ensure(packets["offsets"]);
        const auto arrival = Column<std::int64_t>::ensure(packets["arrival_ns"]);
        const auto origin = Column<std::uint32_t>::ensure(packets["origin"]);
        if (!bytes || !offsets || !arrival || !origin) throw py::value_error("packets: columns must be numeric");
        check_shape(offsets, "offsets", {arrival.size() + 1});
        check_shape(origin, "origin", {arrival.size()});
        const PacketColumns p{{bytes.data(), std::size_t(bytes.size())},
                              {offsets.data(), std::size_t(offsets.size())},
                              {arrival.data(), std::size_t(arrival.size())},
                              {origin.data(), std::size_t(origin.size())}};
        without_gil([&](std::string* why) { return w.append_packets(source_id, p, why); });
      }, py::arg("source_id"), py::arg("packets"), "Appends the raw reads of Source.drain_packets().")
      .def("flush", [](TakeWriter& w) {
        std::string error;
        check(w.flush(&error), error);
      })
      .def("close", [](TakeWriter& w) {
        without_gil([&](std::string* why) { return w.close(why); });
      }, "Commits and makes the take one self-contained file. Safe to call twice.")
      .def_property_readonly("samples_written", &TakeWriter::samples_written)
      .def_property_readonly("packets_written", &TakeWriter::packets_written)
      .def_property_readonly("path", &TakeWriter::path);

  m.def("create_take", [](const std::string& path, const std::vector<std::pair<std::string, std::string>>& meta)
            -> py::tuple {
    std::string error;
    std::unique_ptr<TakeWriter> w;
    {
      py::gil_scoped_release release;
      w = TakeWriter::create(path, meta, &error);
    }
    if (!w) return py::make_tuple(py::none(), error);
    return py::make_tuple(py::cast(std::move(w)), py::none());
  }, py::arg("path"), py::arg("meta"),
     "(NativeTakeWriter, None) or (None, error): a new take; meta as [(key, value)].");

  py::class_<CounterOrder>(m, "CounterOrder",
      "The native CounterOrder (microcap.record's, which stays the reference): for the tests.")
      .def(py::init<std::int64_t>(), py::arg("hold_ns"))
      .def("push", [](CounterOrder& o, const py::dict& samples) { o.push(samples_from(samples)); })
      .def("ready", [](CounterOrder& o, std::int64_t now_ns, bool everything) {
        std::vector<SensorSample> out;
        o.ready(now_ns, everything, out);
        return columns_of(out);
      }, py::arg("now_ns"), py::arg("everything") = false,
         "What can be written now: sensor_id, sequence and arrival_ns, grouped by sensor.")
      .def_property_readonly("holding", &CounterOrder::holding);

  py::class_<PyRecorder>(m, "Recorder",
      "microcap record's loop on a native thread: Source (packets=True, keep_late=True) into a "
      "NativeTakeWriter, late samples held hold_ns and written in counter order.")
      .def(py::init([](py::object source, py::object writer, std::int64_t source_id, std::int64_t hold_ns) {
        if (hold_ns < 0) throw py::value_error("hold_ns must be >= 0");
        RecorderOptions options;
        options.hold_ns = hold_ns;
        auto r = std::make_unique<PyRecorder>();
        r->recorder = std::make_unique<Recorder>(source.cast<Source&>(), writer.cast<TakeWriter&>(),
                                                 source_id, options);
        r->source = std::move(source);
        r->writer = std::move(writer);
        return r;
      }), py::arg("source"), py::arg("writer"), py::arg("source_id"), py::arg("hold_ns") = 50'000'000)
      .def("wait_ended", [](PyRecorder& r, double timeout_s) {
        if (!(timeout_s >= 0.0)) throw py::value_error("wait_ended: timeout_s must be >= 0");
        py::gil_scoped_release release;
        return r.recorder->wait_ended(int(std::min(timeout_s, 3600.0) * 1000.0 + 0.5));
      }, py::arg("timeout_s"),
         "Blocks (without the GIL) until the loop ended by itself (the source finished or failed, "
         "or a write failed) or timeout_s passed; True if it ended.")
      .def("finish", [](PyRecorder& r) {
        without_gil([&](std::string* why) { return r.recorder->finish(why); });
      }, "Stops the loop, closes the source and writes what is left. Safe to call twice.")
      .def_property_readonly("samples_written", [](const PyRecorder& r) { return r.recorder->samples_written(); })
      .def_property_readonly("packets_written", [](const PyRecorder& r) { return r.recorder->packets_written(); });
}
