"""SimLink on its own: loss, latency, order, outages and permanent loss (ManualClock, no threads)."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.clock import ManualClock
from groundstation.sim.faults import SimLink
from groundstation.sim.protocol import NULL_HEADER
from groundstation.sim.settings import SimSettings


def make_link(**settings) -> tuple[SimLink, ManualClock]:
    clock = ManualClock(100.0)
    settings.setdefault("radio_loss_mode", "drop")
    s = SimSettings(radio_latency_jitter_ms=0.0, radio_null_packet_hz=0.0, **settings)
    link = SimLink(clock, s, np.random.default_rng(7))
    link.attach()
    return link, clock


def test_latency_holds_packets_until_due():
    link, clock = make_link(radio_latency_ms=30.0)
    link.send_up(0x3C, b"\x01")
    assert link.pop_up(clock.now()) == []
    clock.advance(0.029)
    assert link.pop_up(clock.now()) == []
    clock.advance(0.002)
    assert link.pop_up(clock.now()) == [(0x3C, b"\x01")]


def test_runtime_latency_change_applies_to_new_packets():
    link, clock = make_link(radio_latency_ms=0.0)
    link.set_latency(150.0)
    link.send_down(0x5E, b"x")
    assert link.recv_down(0.0) is None
    clock.advance(0.151)
    assert link.recv_down(0.0) == (0x5E, b"x")


def test_jitter_never_reorders():
    clock = ManualClock(0.0)
    link = SimLink(
        clock,
        SimSettings(radio_latency_ms=5, radio_latency_jitter_ms=20, radio_loss_rate=0.3),
        np.random.default_rng(1),
    )
    link.attach()
    for i in range(200):
        link.send_up(0x3C, bytes([i]))
        clock.advance(0.001)
    clock.advance(1.0)
    got = [d[0] for _, d in link.pop_up(clock.now())]
    assert got == list(range(200))


def test_loss_rate_is_close_to_the_setting_and_seeded():
    link, _clock = make_link(radio_loss_rate=0.2)
    delivered = sum(link.send_up(0x3C, b"\x00")[0] for _ in range(5000))
    assert delivered / 5000 == pytest.approx(0.8, abs=0.03)
    assert link.stats().quality_pct == pytest.approx(80.0, abs=12.0)
    a, _ = make_link(radio_loss_rate=0.5)
    b, _ = make_link(radio_loss_rate=0.5)
    assert [a.send_up(0x3C, b"")[0] for _ in range(100)] == [
        b.send_up(0x3C, b"")[0] for _ in range(100)
    ]


def test_outage_silences_both_ways_for_its_length():
    link, clock = make_link(radio_latency_ms=0.0)
    link.start_outage(0.5, start_in_s=0.1)
    assert link.is_up()
    clock.advance(0.2)
    assert not link.is_up()
    assert link.down_since() == pytest.approx(100.1)
    assert not link.send_up(0x3C, b"a")[0] and not link.send_down(0x5E, b"b")
    clock.advance(0.45)
    assert link.is_up() and link.down_since() is None
    assert link.send_up(0x3C, b"c")[0]


def test_permanent_loss_until_restore():
    link, clock = make_link()
    link.lose_permanently()
    clock.advance(60.0)
    assert not link.is_up() and link.down_since() == pytest.approx(100.0)
    link.restore()
    assert link.is_up()


def test_outages_from_settings_are_relative_to_world_start():
    link, clock = make_link(radio_outages_s=[(1.0, 0.5)], radio_permanent_loss_at_s=10.0)
    link.schedule_from_settings(clock.now())
    clock.advance(1.2)
    assert not link.is_up()
    clock.advance(0.5)
    assert link.is_up()
    clock.advance(9.0)
    assert not link.is_up()


def test_null_packets_carry_rssi_when_idle():
    clock = ManualClock(0.0)
    link = SimLink(
        clock,
        SimSettings(
            radio_null_packet_hz=50,
            radio_latency_ms=0,
            radio_latency_jitter_ms=0,
            radio_rssi_dbm=-52,
        ),
        np.random.default_rng(0),
    )
    link.attach()
    for _ in range(10):
        clock.advance(0.01)
        link.tick(clock.now())
    packets = []
    while (p := link.recv_down(0.0)) is not None:
        packets.append(p)
    assert 4 <= len(packets) <= 6
    header, data = packets[0]
    assert header == NULL_HEADER and data[0] == 0x01 and abs(data[1] - 52) <= 4


def test_the_last_packet_not_yet_sent_can_be_taken_back() -> None:
    link, clock = make_link(radio_latency_ms=10.0)
    link.send_up(0x3C, b"\x01")
    clock.advance(0.004)
    assert not link.take_back_last_up(clock.now() - 0.001)  # handed over too long ago
    link.send_up(0x3C, b"\x02")
    link.send_up(0x3C, b"\x03")
    assert link.take_back_last_up(clock.now() - 0.001)  # only the newest one
    link.send_up(0x3C, b"\x04")
    clock.advance(0.011)
    assert link.pop_up(clock.now()) == [(0x3C, b"\x01"), (0x3C, b"\x02"), (0x3C, b"\x04")]
    assert link.stats().up_sent == 3


def test_nothing_flows_while_detached():
    link, _clock = make_link()
    link.detach()
    assert not link.send_up(0x3C, b"a")[0]
    assert not link.send_down(0x5E, b"b")


def test_bad_fault_values_are_rejected():
    link, _ = make_link()
    with pytest.raises(ValueError, match="loss rate"):
        link.set_loss_rate(1.5)
    with pytest.raises(ValueError, match="latency"):
        link.set_latency(-1.0)
    with pytest.raises(ValueError, match="duration"):
        link.start_outage(0.0)


def test_retry_mode_turns_loss_into_delay_and_busy_radio():
    link, clock = make_link(
        radio_loss_mode="retry",
        radio_loss_rate=0.5,
        radio_latency_ms=0.0,
        radio_retry_interval_ms=1.0,
    )
    results = [link.send_up(0x3C, i.to_bytes(2, "little")) for i in range(400)]
    assert all(ok for ok, _ in results)  # nothing is ever lost
    busy = [done - clock.now() for _, done in results]
    assert max(busy) >= 0.002 and np.mean(busy) == pytest.approx(
        0.001, abs=0.0004
    )  # p/(1-p) retries
    assert link.stats().quality_pct < 70.0
    clock.advance(1.0)
    assert [int.from_bytes(d, "little") for _, d in link.pop_up(clock.now())] == list(range(400))


def test_retry_mode_waits_out_a_short_outage_and_gives_up_on_a_long_one():
    link, clock = make_link(
        radio_loss_mode="retry", radio_latency_ms=0.0, radio_link_error_after_s=0.2
    )
    link.start_outage(0.1)
    ok, done = link.send_up(0x3C, b"a")
    assert ok and done == pytest.approx(100.1)
    assert link.pop_up(clock.now() + 0.09) == []
    assert link.pop_up(clock.now() + 0.1) == [(0x3C, b"a")]
    clock.advance(0.2)
    link.start_outage(5.0)
    ok, done = link.send_up(0x3C, b"b")
    assert not ok and done == pytest.approx(clock.now() + 0.2)
