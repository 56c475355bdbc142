# SPDX-License-Identifier: GPL-3.0-or-later
"""The live heading estimator's cheap steps against the pure-Python reference they replace
(causal_worlds.py, joint_accel.py): the same numbers, on random inputs with gaps."""
import math

import numpy as np

from microcap import qmath
from microcap.drift import bin_measurements
from microcap.joint_accel import (LOWPASS_FRAMES, EdgeAccel, centre_terms, edge_measurement, frame_terms,
                                  lowpass_at)
from microcap.joint_constraints import CORR_S, Edge, EdgeScales


def _inputs(rng, frames=230, sensors=5):
    world = qmath.normalize(rng.normal(size=(frames, sensors, 4)))
    acc = rng.normal(0.0, 3.0, (frames, sensors, 3))
    rate = rng.normal(0.0, 2.0, (frames, sensors, 3))
    acc[40, 1] = np.nan            # a sample without acceleration
    rate[:, 3] = np.nan            # a sensor that sends no rates (they come from its orientations)
    world[100:103, 2] = np.nan     # a gap
    return world, acc, rate


def test_centre_terms_made_in_shares_at_the_measured_rows_are_the_reference_there():
    rng = np.random.default_rng(5)
    world, acc, rate = _inputs(rng)
    rows = np.concatenate([[0, LOWPASS_FRAMES, LOWPASS_FRAMES + 1], np.arange(20, 230, 5), [229]])
    a_all, b_all = centre_terms(world, acc, rate, 0.01)
    # Per frame in three shares (a live bin's steps), then low-passed at the rows alone.
    parts = [frame_terms(world, acc, rate, 0.01, slice(lo, hi)) for lo, hi in ((0, 77), (77, 154), (154, 230))]
    a = lowpass_at(np.concatenate([p[0] for p in parts]), rows)
    b = lowpass_at(np.concatenate([p[1] for p in parts]), rows)
    assert a.shape == (len(rows),) + a_all.shape[1:] and b.shape == (len(rows),) + b_all.shape[1:]
    np.testing.assert_array_equal(np.isnan(a), np.isnan(a_all[rows]))
    np.testing.assert_array_equal(np.isnan(b), np.isnan(b_all[rows]))
    # The triangle's reach at the ends (the angular acceleration has none at the first frame).
    assert np.isnan(a[:2]).all() and np.isfinite(a[2, 0]).all() and np.isnan(a[-1]).all()
    assert np.isnan(a[:, 2][np.abs(rows - 101) <= LOWPASS_FRAMES + 1]).all()
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(a_all[rows]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.nan_to_num(b), np.nan_to_num(b_all[rows]), rtol=0, atol=1e-9)


def test_an_edge_measured_from_its_joint_centre_terms_as_the_reference_measures_it():
    """joint_accel.edge_measurement (a live tick's) against drift.bin_measurements with an
    EdgeAccel, for one bin of one edge: the same measurement and information; too few frames with
    every term: None (the reference measures the edge by its orientations then)."""
    rng = np.random.default_rng(8)
    rows = 40
    a_p, a_c = rng.normal(0.0, 4.0, (2, rows, 3, 3))
    b_p, b_c = rng.normal(0.0, 3.0, (2, rows, 3))
    a_p[3] = np.nan                      # a frame without a term
    prior = rng.normal(0.0, 0.1, 6)
    times = np.arange(rows) * 0.05
    edge = Edge(0, 1, 1, ["l_knee"], np.array([0.0, 0.0, 0.0, 1.0]), np.full(3, -1.0), np.full(3, 1.0),
                np.zeros(3, bool), math.inf)
    orientations = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (rows, 2, 1))
    weight = min(0.05 / CORR_S, 1.0)
    for x in (0.0, 0.3, -2.0):
        accel = EdgeAccel(a_p, b_p, a_c, b_c, prior, correlated=7.0)
        bins = bin_measurements([edge], [EdgeScales()], orientations, [np.zeros(3)], times,
                                np.full((rows, 1), x), bin_s=5.0, accel=[accel])
        z, information = edge_measurement(a_p, b_p, a_c, b_c, prior, x, weight, 7.0)
        assert information > 0
        np.testing.assert_allclose([z, information], [bins.z[0, 0], bins.information[0, 0]], rtol=1e-9)
    assert edge_measurement(a_p[:4], b_p[:4], a_c[:4], b_c[:4], prior, 0.0, weight, 7.0) is None


def test_the_live_grid_made_sample_by_sample_is_the_numpy_grid(loa1):
    """live_headings.LiveWorlds._take and grid (loops over a tick's few samples) against
    _take_reference and grid_reference (numpy, all at once): the same instants and values
    from the same drained chunks, with an
    unknown sensor, samples without acceleration or rate, two at one instant, a drain out of
    order, a sensor silent for a while and one that sends nothing until late."""
    from microcap.live_headings import LiveWorlds
    from microcap.take import HAS_ACCEL, HAS_RATE
    rng = np.random.default_rng(4)
    ids, count = [3, 7, 9, 12], 900
    sensor = rng.choice(ids + [200], count)
    arrival = 10**9 + np.cumsum(rng.integers(0, 4_000_000, count))
    arrival[100] = arrival[99]                                   # two at one instant
    arrival[[300, 301]] = arrival[[301, 300]]                    # out of order within a drain
    sensor[(arrival > arrival[400]) & (arrival < arrival[520]) & (sensor == 7)] = 3  # silent a while
    sensor[(np.arange(count) < 250) & (sensor == 12)] = 9        # nothing until late
    samples = {"sensor_id": sensor.astype(np.uint16), "arrival_ns": arrival,
               "fields": rng.choice([0, HAS_ACCEL, HAS_RATE, HAS_ACCEL | HAS_RATE], count).astype(np.uint32),
               "orientation": rng.normal(size=(count, 4)).astype(np.float32),
               "acceleration": rng.normal(size=(count, 3)).astype(np.float32),
               "angular_rate": rng.normal(size=(count, 3)).astype(np.float32)}
    made = [LiveWorlds(loa1, ids, ["pelvis", "l_thigh", "r_thigh", "l_calf"], list("abcd"), "tpose",
                       10**9, 2 * 10**9, 20.0, reference=ref) for ref in (False, True)]
    cuts = np.concatenate([[0], np.sort(rng.choice(np.arange(1, count), 60, replace=False)), [count]])
    instants = 0
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        chunk = {k: v[lo:hi] for k, v in samples.items()}
        (due, grid), (due_ref, grid_ref) = [((w._take_reference if w.reference else w._take)(chunk), w.grid())[1]
                                            for w in made]
        assert due == due_ref
        instants += len(due)
        for got, want in zip(grid or [], grid_ref or []):
            assert got.dtype == want.dtype == np.float32
            np.testing.assert_array_equal(got, want)
    assert instants > 150 and made[0].next_ns == made[1].next_ns


class _Estimator:
    """Stands in for CausalWorlds behind LiveWorlds.feed: counts updates and steps; `due` steps
    are left of a bin."""

    def __init__(self):
        self.times, self.steps, self.due = [], 0, 0

    @property
    def steps_due(self):
        return self.due > 0

    def update(self, time_s, *_columns, turned=True):
        self.times.append(time_s)

    def measure(self, count, steps=False):
        if self.due:
            self.steps, self.due = self.steps + 1, self.due - 1


def test_a_feed_does_the_grid_or_a_step_while_ticks_come_often_and_both_when_they_do_not(loa1):
    """At 60 feeds a second a measurement step gets a feed of its own (the grid's instants wait
    for the next, none lost); at 30 a second (more than GRID_WAIT_NS apart) each feed does both."""
    from microcap.live_headings import LiveWorlds
    from microcap.take import HAS_ACCEL, HAS_RATE
    for per_second, alternate in ((60, True), (30, False)):
        worlds = LiveWorlds(loa1, [1, 2], ["pelvis", "l_thigh"], ["a", "b"], "tpose", 0, 10**9, 20.0)
        worlds.estimator = stub = _Estimator()
        instants, kinds = 0, []
        for k in range(120):
            arrival = np.arange(k * 10**9 // per_second, (k + 1) * 10**9 // per_second, 5_000_000)
            n = len(arrival)
            chunk = {"sensor_id": np.tile([1, 2], n)[:n].astype(np.uint16), "arrival_ns": arrival,
                     "fields": np.full(n, HAS_ACCEL | HAS_RATE, np.uint32),
                     "orientation": np.ones((n, 4), np.float32), "acceleration": np.zeros((n, 3), np.float32),
                     "angular_rate": np.zeros((n, 3), np.float32)}
            if k == 20:
                stub.due = 30          # a bin's steps come due
            steps = stub.steps
            got = worlds.feed(chunk)
            instants += got
            kinds.append((got > 0, stub.steps > steps))
        assert stub.steps == 30 and stub.due == 0
        # every instant up to the last sample less the lag, once each, in order
        assert instants == len(stub.times) and np.all(np.diff(stub.times) > 0)
        assert stub.times[-1] * 1e9 >= 120 * 10**9 // per_second - 5_000_000 - worlds.lag_ns - worlds.step_ns
        during = kinds[20:20 + (60 if alternate else 30)]     # the feeds the 30 steps took
        if alternate:
            assert all(grid != step for grid, step in during)    # one or the other, in turn
        else:
            assert all(grid and step for grid, step in during)


def test_the_bin_orientations_in_one_matrix_a_sensor_are_the_reference_chain():
    """causal_worlds._segment_matrices (q_HW Z(-δ_i) R q_SB,i as R @ M_i, made once) against the
    chain _queue's reference makes per bin: each reading turned, then calibrated_orientations,
    with the calibration's sensors in another order than the readings' columns, and a gap."""
    from types import SimpleNamespace
    from microcap.causal_worlds import _segment_matrices
    from microcap.frames import Frames
    from microcap.joint_constraints import turn_about_z
    from microcap.worlds import calibrated_orientations
    rng = np.random.default_rng(9)
    segments = ["pelvis", "l_thigh", "r_thigh", "l_calf"]
    readings = qmath.normalize(rng.normal(size=(40, 4, 4))).astype(np.float32)
    readings[7, 2] = np.nan
    relative = rng.uniform(-math.pi, math.pi, 4)
    calibration = SimpleNamespace(world_to_hanim=qmath.normalize(rng.normal(size=4)),
                                  sensors=[SimpleNamespace(segment=s) for s in ("l_calf", "pelvis", "r_thigh", "l_thigh")],
                                  mountings=qmath.normalize(rng.normal(size=(4, 4))).astype(np.float32))
    turned = qmath.mul(turn_about_z(-relative)[None], readings.astype(np.float64))
    want = calibrated_orientations(calibration, Frames(np.arange(40) * 0.05, turned.astype(np.float32),
                                                       list("abcd"), segments))
    columns, matrices = _segment_matrices(calibration, segments, relative)
    got = np.einsum("fsj,sji->fsi", readings[:, columns].astype(np.float64), matrices)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(np.nan_to_num(got), np.nan_to_num(want), rtol=0, atol=1e-6)
