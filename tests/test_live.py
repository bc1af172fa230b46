"""forcelfd teleop --live: a WebSocket client (websockets, speaking Foxglove's protocol)
connects, sees the advertised channels and receives the loop's values, decimated."""

import json
import struct
import threading
import time

import numpy as np
import pytest

pytest.importorskip("foxglove")
ws_client = pytest.importorskip("websockets.sync.client")

from forcelfd.app.teach import TeachConfig, TeachSession  # noqa: E402
from forcelfd.live import WRENCH_FIELDS, LiveView  # noqa: E402
from forcelfd.session import SessionReader, new_record  # noqa: E402

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # foxglove-sdk 0.30 speaks the first


class _Client:
    """Connects, reads the advertisement, subscribes to ``topics`` and collects messages."""

    def __init__(self, ws, topics):
        self.ws = ws
        self.channels = {}
        while not set(topics) <= {c["topic"] for c in self.channels.values()}:
            msg = json.loads(self.ws.recv(timeout=10))
            if msg.get("op") == "advertise":
                self.channels.update({c["id"]: c for c in msg["channels"]})
        by_topic = {c["topic"]: cid for cid, c in self.channels.items()}
        self.subs = {i: by_topic[t] for i, t in enumerate(topics, 1)}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": c}
                                                                     for i, c in self.subs.items()]}))
        self.got: dict[str, list] = {t: [] for t in topics}
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the server closed
                return
            if isinstance(data, bytes) and data[0] == 0x01:  # message data
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                topic = self.channels[self.subs[sub]]["topic"]
                self.got[topic].append((log_time, data[13:]))

    def close(self):
        self._stop.set()
        self.thread.join(5)


def _drain(client, topic, quiet_s=0.3, limit_s=5.0):
    """Wait until ``client`` has received nothing new on ``topic`` for ``quiet_s`` (messages still
    in flight when the publisher stopped), at most ``limit_s``."""
    deadline, n, last = time.monotonic() + limit_s, -1, time.monotonic()
    while time.monotonic() < deadline:
        if len(client.got[topic]) != n:
            n, last = len(client.got[topic]), time.monotonic()
        elif time.monotonic() - last >= quiet_s:
            return
        time.sleep(0.05)


def _connect(port):
    return ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=10)


def test_a_client_receives_the_advertised_channels_with_the_loops_values(tmp_path):
    out = tmp_path / "s.mcap"
    session = TeachSession(TeachConfig(task="ball-in-box", max_demo_s=0.6, live=0, live_rate_hz=100), out=out)
    try:
        live = session.live
        with _connect(live.port) as ws:
            client = _Client(ws, ["/wrench/external", "/loop", "/tf", "/wrench/arrow"])
            assert set(live.topics) <= {c["topic"] for c in client.channels.values()}
            enc = {c["topic"]: (c["encoding"], c["schemaName"]) for c in client.channels.values()}
            assert enc["/tf"] == ("protobuf", "foxglove.FrameTransforms") and enc["/wrench/external"][0] == "json"
            session.record(1)
            client.close()
    finally:
        counts = session.close()
    rec = SessionReader(out).records
    by_t = {int(t): i for i, t in enumerate(rec["t_ns"])}
    got = client.got["/wrench/external"]
    assert len(got) >= 3 and session.live.published >= len(got)
    for log_time, payload in got:  # each is a record's external wrench at that record's time
        r = rec[by_t[log_time - session.live.epoch_offset_ns]]
        w = json.loads(payload)
        np.testing.assert_array_equal([w[k] for k in ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")], r["wrench_ext"])
    loops = [json.loads(p) for _, p in client.got["/loop"]]
    assert all(x["cycle"] % session.live.every == session.live.every - 1 for x in loops)  # every 10th cycle
    assert client.got["/tf"] and client.got["/wrench/arrow"]
    assert counts["records"] == len(rec)


def test_the_listener_drops_the_oldest_and_never_blocks():
    live = LiveView(port=0, rate_hz=1000.0)
    try:
        rec = new_record()
        for k in range(10):
            rec["cycle"] = k
            live(None, rec)  # nobody publishes: the pending deque keeps the newest few
        assert live.kept == 10 and live.dropped == 6 and live.published == 0
        assert live.publish(until_ns=0) == 0  # no time left: nothing is published, nothing waits
        assert live.publish() == 4 and live.published == 4 and live.errors == 0  # a record of zeros too
    finally:
        live.close()
    assert set(WRENCH_FIELDS) <= set(live.topics)


def test_on_the_wall_clock_the_view_publishes_in_the_loops_slack(tmp_path):
    from forcelfd.app.device_process import ProcessTeachSession

    out = tmp_path / "s.mcap"
    # 2 s, not 0.5: on a busy machine the server may take the subscription a while after it is sent
    # (the protocol has no acknowledgement), and a 0.5 s demonstration could end before it did
    session = ProcessTeachSession(TeachConfig(task="ball-in-box", realtime=True, max_demo_s=2.0, live=0), out=out)
    try:
        assert session.live._thread is None  # no thread of its own: the clock's slack task publishes
        with _connect(session.live.port) as ws:
            client = _Client(ws, ["/wrench/external"])
            session.record(1)
            _drain(client, "/wrench/external")
            client.close()
    finally:
        session.close()
    rec = SessionReader(out).records
    got = client.got["/wrench/external"]
    assert session.live.published >= len(got) > 0 and session.live.errors == 0
    by_t = {int(t): i for i, t in enumerate(rec["t_ns"])}
    for log_time, payload in got:  # epoch times by the session's recorded reference
        r = rec[by_t[log_time - session.live.epoch_offset_ns]]
        np.testing.assert_array_equal(list(json.loads(payload).values()), r["wrench_ext"])


def test_teleop_live_reports_the_view_in_its_summary(tmp_path, capsys):
    from forcelfd.cli import main

    assert main(["teleop", "--sim", "--demos", "1", "--max-demo-s", "0.2", "--out", str(tmp_path / "s.mcap"),
                 "--live", "0", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["live"]["port"] > 0 and res["live"]["errors"] == 0
    assert main(["teleop", "--sim", "--demos", "1", "--out", str(tmp_path / "t.mcap"), "--live", "70000"]) != 0
    assert "port must be 0-65535" in capsys.readouterr().err
    assert not list(tmp_path.glob("t.mcap*"))  # refused before anything was reserved
