import shutil
import subprocess
import sys
import time

import can
import numpy as np
import pytest
from linkvla.apps.can_dump import main as dump_main
from linkvla.bridge import canbus
from linkvla.bridge.can_check import Checker
from linkvla.core import can_layout as layout

POINTS = [(1.0 + i * 1.01, -0.333 * i) for i in range(20)] + [(0.25 * i, 0.07 * i) for i in range(1, 11)]


def _plan(tid=9, status=layout.VALID):
    return canbus.PlanFrameInput(trajectory_id=tid, status=status, points=POINTS, n_path=20, desired_speed=4.321,
                                 frame_time=time.monotonic() - 0.030)


def _drain(bus):
    out = []
    while (msg := bus.recv(timeout=0.05)) is not None:
        out.append(msg)
    return out


@pytest.mark.parametrize("fd", [False, True])
def test_plan_frames_decode_with_cantools_to_the_waypoints(fd):
    enc = canbus.Encoder(fd=fd)
    msgs = enc.plan(_plan(), time.monotonic())
    assert len(msgs) == (3 if fd else 31) and all(len(m.data) == (64 if fd else 8) for m in msgs)
    checker = Checker()
    done = [t for m in msgs for t in checker.feed(m)]
    assert checker.errors == [] and len(done) == 1
    traj = done[0]
    assert traj["status"] == "VALID" and traj["trajectory_id"] == 9 and traj["desired_speed"] == pytest.approx(4.32)
    assert 25 <= traj["plan_age_ms"] <= 1000
    np.testing.assert_allclose(traj["points"], POINTS, atol=0.005 + 1e-9)  # DBC resolution: 1 cm


def test_counter_rolls_over_and_a_gap_is_reported():
    enc = canbus.Encoder()
    msgs = [m for _ in range(3) for m in enc.plan(_plan(), time.monotonic())]  # 93 frames: 3 x 31
    counters = [m.data[1] & 0x0F for m in msgs if m.arbitration_id == layout.POINT]
    assert counters[:18] == list(range(16)) + [0, 1]
    checker = Checker()
    for i, m in enumerate(msgs):
        if i != 40:  # lose one point frame
            checker.feed(m)
    assert any("counter jumped" in e and "1 frames lost" in e for e in checker.errors)


def test_a_flipped_bit_fails_the_crc():
    msg = canbus.Encoder().plan(_plan(), time.monotonic())[5]
    assert canbus.verify(msg.arbitration_id, bytes(msg.data))
    data = bytearray(msg.data)
    data[5] ^= 0x04
    assert not canbus.verify(msg.arbitration_id, bytes(data))
    checker = Checker()
    checker.feed(can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False))
    assert checker.errors and "CRC mismatch" in checker.errors[0]
    # the same bytes read as another message id fail too: the data id differs
    assert not canbus.verify(layout.HEADER, bytes(msg.data))


def test_invalid_is_sent_after_a_missed_deadline_and_the_heartbeat_keeps_its_rate():
    tx, rx = can.Bus(interface="virtual", channel="deadline"), can.Bus(interface="virtual", channel="deadline")
    sender = canbus.CanSender(tx, heartbeat_s=0.02, deadline_s=0.15).start()
    sender.submit(_plan(tid=3))
    t_end = time.monotonic() + 0.6
    x = np.random.default_rng(0).standard_normal((300, 300))
    while time.monotonic() < t_end:  # the main thread is busy, as it is while a plan computes
        x = np.tanh(x @ x.T / 300)
    sender.stop()
    msgs = _drain(rx)
    tx.shutdown()
    rx.shutdown()
    checker = Checker()
    trajs = [t for m in msgs for t in checker.feed(m)]
    assert checker.errors == []
    assert [t["status"] for t in trajs][:2] == ["VALID", "INVALID_DEADLINE"]
    assert all(t["points"] == [] for t in trajs[1:]) and sender.deadline_misses >= 2
    beats = [m.timestamp for m in msgs if m.arbitration_id == layout.STATUS]
    assert len(beats) >= 0.5 * 0.6 / 0.02  # nominal 30 in 0.6 s; a stalled thread would send a handful
    assert checker.last_status["state"] == "STOPPING"


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_dump_tool_reads_logs_and_reports_errors(tmp_path, capsys, suffix):
    path = tmp_path / f"plans{suffix}"
    writer = can.Logger(str(path))
    enc = canbus.Encoder()
    t = time.time()
    for i, m in enumerate(enc.plan(_plan(tid=1), time.monotonic()) + enc.plan(_plan(tid=2), time.monotonic())):
        m.timestamp = t + i * 1e-3
        writer.on_message_received(m)
    writer.stop()
    assert dump_main(["--log", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [__import__("json").loads(line)["trajectory_id"] for line in out[:2]] == [1, 2]
    # the same log with one frame's payload corrupted
    bad = tmp_path / f"bad{suffix}"
    writer = can.Logger(str(bad))
    for i, m in enumerate(can.LogReader(str(path))):
        if i == 7:
            m.data = bytearray(m.data)
            m.data[6] ^= 0xFF
        writer.on_message_received(m)
    writer.stop()
    assert dump_main(["--log", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "CRC mismatch" in err and "trajectory 1: 29 of 30 points" in err


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is needed to compile the generated C code")
def test_generated_c_source_compiles(tmp_path):
    out = subprocess.run([sys.executable, "-m", "cantools", "generate_c_source", str(canbus.DBC_FILE),
                          "-o", str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    sources = list(tmp_path.glob("*.c"))
    assert sources
    for src in sources:
        cc = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", str(src), "-o",
                             str(src.with_suffix(".o"))], capture_output=True, text=True, cwd=tmp_path)
        assert cc.returncode == 0, cc.stderr


def test_the_committed_dbc_is_what_make_dbc_writes_from_the_layout_constants():
    from linkvla.bridge.make_dbc import build

    assert canbus.DBC_FILE.read_text() == build()
    db = canbus.load_dbc()
    assert {m.frame_id: m.name for m in db.messages} == layout.MESSAGE_NAMES
    choices = db.get_message_by_frame_id(layout.STATUS).get_signal_by_name("State").choices
    assert {int(k): str(v) for k, v in choices.items()} == layout.STATE_NAMES
    fd = db.get_message_by_frame_id(layout.PLAN_FD)
    assert sum(s.name.endswith("_X") for s in fd.signals) == layout.FD_POINTS


class FlakyBus:
    """A virtual bus that refuses every frame while `down` is set, as a full transmit queue or a link
    that went away does (python-can raises CanOperationError)."""

    def __init__(self, channel):
        self.inner, self.down = can.Bus(interface="virtual", channel=channel), False

    def send(self, msg, timeout=None):
        if self.down:
            raise can.CanOperationError("Transmit buffer full")
        self.inner.send(msg, timeout)


def test_a_bus_that_refuses_frames_is_counted_and_the_heartbeat_returns_with_it():
    tx, rx = FlakyBus("flaky"), can.Bus(interface="virtual", channel="flaky")
    sender = canbus.CanSender(tx, heartbeat_s=0.02, deadline_s=10.0).start()
    time.sleep(0.1)
    tx.down = True
    time.sleep(0.2)
    down_at = time.time()
    sender.submit(_plan(tid=4))  # lost with the bus down
    time.sleep(0.1)
    tx.down = False
    back_at = time.time()
    time.sleep(0.2)
    sender.submit(_plan(tid=5))
    time.sleep(0.1)
    assert sender._thread.is_alive()  # the refusals did not end the sender thread
    sender.stop()
    msgs = _drain(rx)
    tx.inner.shutdown()
    rx.shutdown()
    assert sender.send_errors >= 10 + 31  # ~15 heartbeats and plan 4
    assert "CanOperationError: Transmit buffer full" in sender.last_send_error
    beats_after = [m for m in msgs if m.arbitration_id == layout.STATUS and m.timestamp > back_at]
    assert len(beats_after) >= 5  # the heartbeat came back with the bus
    assert not [m for m in msgs if down_at - 0.15 < m.timestamp < back_at]  # nothing went out while it was down
    checker = Checker()
    trajs = [t for m in msgs for t in checker.feed(m)]
    assert [t["trajectory_id"] for t in trajs] == [5]  # plan 4 is lost, not sent late


class FullDisk(can.Listener):
    def __init__(self):
        self.written = 0

    def on_message_received(self, msg):
        if self.written == 3:
            raise OSError(28, "No space left on device")
        self.written += 1


def test_a_full_disk_stops_the_log_not_the_bus(capsys):
    tx, rx = can.Bus(interface="virtual", channel="fulldisk"), can.Bus(interface="virtual", channel="fulldisk")
    log = FullDisk()
    sender = canbus.CanSender(tx, heartbeat_s=0.02, logger=log).start()
    time.sleep(0.3)
    sender.stop()
    msgs = _drain(rx)
    tx.shutdown()
    rx.shutdown()
    assert log.written == 3 and "No space left on device" in sender.log_error and sender.logger is None
    assert len(msgs) >= 10 and sender.frames_sent == len(msgs)  # the bus went on after the log stopped
    assert "CAN log stopped after 3 frames" in capsys.readouterr().err


def test_the_log_says_transmitted_on_the_bus_channel_at_epoch_times(tmp_path):
    bus = can.Bus(interface="virtual", channel="logged")
    path = tmp_path / "plans.log"
    logger = can.Logger(str(path))
    t0 = time.time()
    sender = canbus.CanSender(bus, heartbeat_s=0.02, logger=logger, channel="can7").start()
    sender.submit(_plan(tid=3))
    time.sleep(0.2)
    sender.stop()
    logger.stop()
    bus.shutdown()
    lines = path.read_text().splitlines()
    assert lines and all(line.split()[1] == "can7" and line.endswith(" T") for line in lines), lines[:3]
    msgs = list(can.LogReader(str(path)))
    assert len(msgs) == len(lines) and not any(m.is_rx for m in msgs)
    assert all(t0 <= m.timestamp <= time.time() for m in msgs)  # epoch seconds, not seconds since start
    checker = Checker()  # and the logged frames still decode to the plan
    assert [t["trajectory_id"] for m in msgs for t in checker.feed(m)] == [3]


def test_the_dbc_declares_an_fd_network_and_the_heartbeat_period():
    db = canbus.load_dbc()
    assert db.dbc.attributes["BusType"].value == "CAN FD"
    assert db.get_message_by_frame_id(layout.STATUS).cycle_time == layout.HEARTBEAT_MS
    assert [m.name for m in db.messages if m.is_fd] == [db.get_message_by_frame_id(layout.PLAN_FD).name]
