"""The simulated Crazyflie through cflib's real Crazyflie/SyncCrazyflie, as a dry run uses it.

Every test connects to a ``sim://`` URI exactly as to a radio URI: cflib downloads the log and
param TOCs, reads every parameter, streams log blocks and sends commander packets; the
assertions look at what cflib reports and at the simulator's truth. Waits are generous upper
bounds on events (never speed assertions).
"""

from __future__ import annotations

import itertools
import threading
import time

import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.log import LogConfig
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from groundstation.clock import MonotonicClock, ScaledClock
from groundstation.sim import protocol as P
from groundstation.sim.driver import install_sim_driver
from groundstation.sim.registry import register_world
from groundstation.sim.settings import SimSettings
from groundstation.sim.supervisor import State
from groundstation.sim.world import SimWorld

_names = itertools.count()


@pytest.fixture(autouse=True)
def _driver():
    install_sim_driver()


@pytest.fixture(scope="module")
def toc_cache(tmp_path_factory):
    """One TOC cache for the module: every default world has the same TOC CRCs."""
    return tmp_path_factory.mktemp("toc-cache")


@pytest.fixture
def make_world():
    worlds: list[SimWorld] = []

    def make(clock=None, **settings) -> tuple[SimWorld, str]:
        world = SimWorld(SimSettings(**settings), clock=clock or MonotonicClock())
        uri = register_world(world, f"test-cflib-{next(_names)}")
        worlds.append(world)
        return world, uri

    yield make
    for w in worlds:
        w.close()


def wait_until(predicate, timeout_s: float = 5.0, period_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return predicate()


def connect(uri: str, cache_dir) -> SyncCrazyflie:
    return SyncCrazyflie(uri, cf=Crazyflie(rw_cache=str(cache_dir)))


def start_log(cf: Crazyflie, names: list[str], period_ms: int = 10) -> list[tuple[int, dict]]:
    samples: list[tuple[int, dict]] = []
    conf = LogConfig("sim-test", period_ms)
    for name in names:
        conf.add_variable(name)
    conf.data_received_cb.add_callback(lambda ts, data, _: samples.append((ts, data)))
    cf.log.add_config(conf)
    conf.start()
    return samples


def test_connect_downloads_tocs_and_streams_the_state_estimate(make_world, toc_cache):
    world, uri = make_world(
        start_position_m=(0.1, -0.2, 0.8), start_yaw_deg=25.0, start_flying=True
    )
    with connect(uri, toc_cache) as scf:
        cf = scf.cf
        assert cf.platform.get_protocol_version() == P.PROTOCOL_VERSION
        x = cf.log.toc.get_element_by_complete_name("stateEstimate.x")
        assert x is not None and x.ctype == "float"
        assert cf.log.toc.get_element_by_complete_name("pm.vbat").ctype == "float"
        assert cf.log.toc.get_element_by_complete_name("supervisor.info").ctype == "uint16_t"
        assert cf.param.toc.get_element_by_complete_name("commander.enHighLevel") is not None
        assert float(cf.param.get_value("posCtlPid.xVelMax")) == pytest.approx(1.0)
        assert cf.param.toc.get_element_by_complete_name("ring.effect").is_persistent()
        samples = start_log(
            cf, ["stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "stateEstimate.yaw"]
        )
        assert wait_until(lambda: len(samples) >= 30)
        _ts, last = samples[-1]
        assert last["stateEstimate.x"] == pytest.approx(0.1, abs=0.02)
        assert last["stateEstimate.y"] == pytest.approx(-0.2, abs=0.02)
        assert last["stateEstimate.z"] == pytest.approx(0.8, abs=0.02)
        assert last["stateEstimate.yaw"] == pytest.approx(25.0, abs=1.0)
        stamps = [t for t, _ in samples]
        assert all(b - a == 10 for a, b in itertools.pairwise(stamps))  # firmware ms, 100 Hz
        assert cf.supervisor.is_armed and cf.supervisor.is_flying and not cf.supervisor.is_locked
    assert world.firmware.bad_packets == 0


def test_second_connect_reads_the_tocs_from_the_cache(make_world, tmp_path):
    world, uri = make_world()
    with connect(uri, tmp_path):
        pass
    first = dict(world.firmware.toc_requests)
    with connect(uri, tmp_path):
        pass
    second = {k: v - first.get(k, 0) for k, v in world.firmware.toc_requests.items()}
    item = P.TOC_ITEM_V2
    assert first[(P.Port.LOGGING, item)] >= len(world.firmware.log_toc)
    assert first[(P.Port.PARAM, item)] >= len(world.firmware.param_toc)
    assert second.get((P.Port.LOGGING, item), 0) == 0 and second.get((P.Port.PARAM, item), 0) == 0
    assert second[(P.Port.LOGGING, P.TOC_INFO_V2)] >= 1  # it still checks the CRC


def test_position_setpoints_through_cflib_move_the_drone(make_world, toc_cache):
    world, uri = make_world(clock=ScaledClock(2.0))
    with connect(uri, toc_cache) as scf:
        cf = scf.cf
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            cf.commander.send_position_setpoint(0.3, 0.2, 0.7, 45.0)
            time.sleep(0.02)
            t = world.truth()
            if abs(t.x_m - 0.3) < 0.02 and abs(t.y_m - 0.2) < 0.02 and abs(t.z_m - 0.7) < 0.02:
                break
        t = world.truth()
        assert (t.x_m, t.y_m, t.z_m) == pytest.approx((0.3, 0.2, 0.7), abs=0.02)
        assert t.yaw_deg == pytest.approx(45.0, abs=3.0)
        # Stop cleanly before the link closes (or the watchdog locks the drone).
        cf.commander.send_stop_setpoint()
        cf.commander.send_notify_setpoint_stop()


def test_watchdog_cuts_motors_two_seconds_after_setpoints_stop(make_world, toc_cache):
    clock = ScaledClock(4.0)
    # A starved physics thread catches up instead of skipping time, so firmware time stays exact.
    world, uri = make_world(clock=clock, max_lag_s=30.0)
    with connect(uri, toc_cache) as scf:
        cf = scf.cf
        t_end = clock.now() + 2.5
        while clock.now() < t_end:
            cf.commander.send_position_setpoint(0.0, 0.0, 1.0, 0.0)
            time.sleep(0.005)
        assert world.drone.body.thrust_cmd > 0
        assert wait_until(lambda: world.firmware.supervisor.state == State.LOCKED, 4.0)
        assert world.drone.body.thrust_cmd == 0
        # When (in simulated time) the firmware reacted, counted from the last setpoint it got.
        last_setpoint_s = world.firmware.commander.setpoint.timestamp_s
        when = {new: t for t, _, new in world.firmware.supervisor.transitions}
        # The supervisor runs at 25 Hz: it reacts within one 40 ms period of each threshold.
        assert 0.5 < when[State.WARNING_LEVEL_OUT] - last_setpoint_s <= 0.5 + 0.042
        assert 2.0 < when[State.EXCEPT_FREE_FALL] - last_setpoint_s <= 2.0 + 0.042
        assert cf.supervisor.is_locked  # cflib reads it from the supervisor port
        # It falls: the level-out sank it ~20 cm first (the PIDs re-initialise on the mode
        # change), so the fall from ~0.8 m may end as a hard landing rather than a crash.
        assert wait_until(lambda: world.crashed or world.drone.body.on_floor, 3.0)


def test_emergency_stop_through_cflib_locks(make_world, toc_cache):
    world, uri = make_world(start_position_m=(0.0, 0.0, 0.5), start_flying=True)
    with connect(uri, toc_cache) as scf:
        scf.cf.supervisor.send_emergency_stop()
        assert wait_until(lambda: scf.cf.supervisor.is_locked, 2.0)
        assert world.drone.body.thrust_cmd == 0


def test_arming_request_is_answered(make_world, toc_cache):
    _world, uri = make_world()
    replies: list[bytes] = []
    with connect(uri, toc_cache) as scf:
        scf.cf.add_port_callback(P.Port.SUPERVISOR, lambda pk: replies.append(bytes(pk.data)))
        scf.cf.supervisor.send_arming_request(True)
        assert wait_until(lambda: any(r[0] == P.SUP_CMD_ARM | P.SUP_RESPONSE for r in replies), 2.0)
        reply = next(r for r in replies if r[0] == P.SUP_CMD_ARM | P.SUP_RESPONSE)
        assert reply[1:3] == bytes([1, 1])  # success, armed


def test_link_statistics_are_reported(make_world, toc_cache):
    _world, uri = make_world(radio_rssi_dbm=-48.0)
    quality: list[float] = []
    rssi: list[float] = []
    with connect(uri, toc_cache) as scf:
        stats = scf.cf.link_statistics
        stats.link_quality_updated.add_callback(quality.append)
        stats.uplink_rssi_updated.add_callback(rssi.append)
        assert wait_until(lambda: len(quality) >= 3 and len(rssi) >= 3, 3.0)
    assert quality[-1] == pytest.approx(100.0, abs=1.0)
    assert rssi[-1] == pytest.approx(48.0, abs=0.5)


def test_added_latency_shows_in_cflib_ping(make_world, toc_cache):
    world, uri = make_world()
    with connect(uri, toc_cache) as scf:
        latency = scf.cf.link_statistics.latency
        assert wait_until(lambda: latency.latency > 0, 3.0)
        assert latency.latency < 100.0
        world.link.set_latency(50.0)
        # cflib reports the 95th percentile of its pings: a round trip is >= 2 x 50 ms now.
        assert wait_until(lambda: latency.latency >= 100.0, 5.0)


def test_air_loss_with_retries_costs_link_quality_not_packets(make_world, toc_cache):
    _world, uri = make_world(radio_loss_rate=0.2, radio_loss_mode="retry")
    quality: list[float] = []
    with connect(uri, toc_cache) as scf:
        scf.cf.link_statistics.link_quality_updated.add_callback(quality.append)
        samples = start_log(scf.cf, ["stateEstimate.z"])
        assert wait_until(lambda: len(samples) >= 50 and len(quality) >= 5, 5.0)
        stamps = [t for t, _ in samples]
    assert all(b - a == 10 for a, b in itertools.pairwise(stamps))  # every log packet arrived
    assert 60.0 < quality[-1] < 95.0


def test_dropping_loss_after_connect_loses_log_packets(make_world, toc_cache):
    world, uri = make_world(radio_loss_mode="drop")
    with connect(uri, toc_cache) as scf:
        world.link.set_loss_rate(0.2)
        samples = start_log(scf.cf, ["stateEstimate.z"])
        assert wait_until(lambda: len(samples) >= 60, 5.0)
        world.link.set_loss_rate(0.0)
        stamps = [t for t, _ in samples]
    expected = (stamps[-1] - stamps[0]) // 10 + 1
    assert 0.65 < len(stamps) / expected < 0.92  # ~80 % of log packets arrive


def test_outage_is_reported_as_connection_lost_and_reconnect_works(make_world, toc_cache):
    world, uri = make_world()
    lost = threading.Event()
    messages: list[str] = []
    cf = Crazyflie(rw_cache=str(toc_cache))
    cf.connection_lost.add_callback(lambda uri, msg: (messages.append(msg), lost.set()))
    with SyncCrazyflie(uri, cf=cf):
        world.link.start_outage(0.6)
        t0 = world.clock.now()
        assert lost.wait(3.0)
        assert world.clock.now() - t0 < 1.0  # surfaced well within a second
        assert "Too many packets lost" in messages[0]
    assert wait_until(lambda: world.link.is_up(), 3.0)
    with connect(uri, toc_cache) as scf:
        assert scf.cf.param.get_value("stabilizer.estimator") == "2"


def test_short_outage_is_silence_without_an_error(make_world, toc_cache):
    world, uri = make_world()
    lost = threading.Event()
    cf = Crazyflie(rw_cache=str(toc_cache))
    cf.connection_lost.add_callback(lambda *_: lost.set())
    with SyncCrazyflie(uri, cf=cf):
        arrivals: list[float] = []
        samples = start_log(cf, ["stateEstimate.z"])
        cf.log.log_blocks[-1].data_received_cb.add_callback(
            lambda *_: arrivals.append(time.monotonic())
        )
        assert wait_until(lambda: len(arrivals) >= 10, 3.0)
        world.link.start_outage(0.12)
        n = len(arrivals)
        assert wait_until(lambda: len(arrivals) >= n + 30, 3.0)
        assert max(b - a for a, b in itertools.pairwise(arrivals)) >= 0.1  # nothing came through
        assert not lost.is_set()
        # Safelink retries hold packets through the outage instead of losing them.
        stamps = [t for t, _ in samples]
        assert all(b - a == 10 for a, b in itertools.pairwise(stamps))


def test_permanent_loss_then_restore(make_world, toc_cache):
    world, uri = make_world()
    lost, failed = threading.Event(), threading.Event()
    cf = Crazyflie(rw_cache=str(toc_cache))
    cf.connection_lost.add_callback(lambda *_: lost.set())
    cf.connection_failed.add_callback(lambda *_: failed.set())
    with SyncCrazyflie(uri, cf=cf):
        world.link.lose_permanently()
        assert lost.wait(3.0)
    cf.open_link(uri)
    assert failed.wait(5.0)  # nothing answers while the link is gone
    world.link.restore()
    with connect(uri, toc_cache) as scf:
        assert scf.cf.platform.get_protocol_version() == P.PROTOCOL_VERSION


def test_unknown_world_fails_with_a_clear_message(toc_cache):
    failed: list[str] = []
    done = threading.Event()
    cf = Crazyflie(rw_cache=str(toc_cache))
    cf.connection_failed.add_callback(lambda uri, msg: (failed.append(msg), done.set()))
    cf.open_link("sim://no-such-world")
    assert done.wait(3.0)
    assert "no simulated world is registered as 'sim://no-such-world'" in failed[0]


def test_close_link_parting_setpoint_never_leaves_the_radio(make_world, toc_cache):
    """cflib's close_link hands a zero-thrust setpoint to the driver and closes at once; the
    Crazyradio driver empties its out-queue on close, so it never reaches the drone. A drone
    hovering under the high-level commander goes on hovering; one flown by a stream levels
    out, then locks and falls, on the supervisor's watchdog alone."""
    world, uri = make_world(start_position_m=(0.0, 0.0, 1.0), start_flying=True)
    with connect(uri, toc_cache):
        pass
    received = world.firmware.packets_by_port.get(P.Port.COMMANDER, 0)
    t_closed = world.clock.now()
    assert wait_until(lambda: world.clock.now() - t_closed > 1.0, 3.0)
    assert world.firmware.packets_by_port.get(P.Port.COMMANDER, 0) == received == 0
    assert world.drone.body.z == pytest.approx(1.0, abs=0.05)
    assert world.firmware.supervisor.state == State.FLYING

    streamed, uri = make_world(start_position_m=(0.0, 0.0, 1.0), start_flying=True)
    with connect(uri, toc_cache) as scf:
        for _ in range(25):
            scf.cf.commander.send_position_setpoint(0.0, 0.0, 1.0, 0.0)
            time.sleep(0.02)
    assert wait_until(lambda: streamed.firmware.supervisor.state == State.WARNING_LEVEL_OUT, 3.0)
    assert streamed.drone.body.z > 0.8  # levelling out, still in the air
    assert wait_until(lambda: streamed.firmware.supervisor.state == State.LOCKED, 4.0)
    assert wait_until(lambda: streamed.drone.body.z < 0.05, 3.0)
