"""vigil.VlmMonitor, vigil.Sentinel and vigil.JointCalibration against a local OpenAI-compatible
server (a thread of this process answering /v1/chat/completions): the same backend, HTTP client and
API-key handling as the CLI, no network."""

from __future__ import annotations

import base64
import json
import struct
import threading
import zlib
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

import vigil

H, K, A = 16, 8, 2


class FakeVlm(ThreadingHTTPServer):
    """Answers every chat completion with ``answer`` and records the requests."""

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), Handler)
        self.answer = "The block is far from the target.\nOverall assessment: failure"
        self.requests: list[tuple[str, dict[str, str], dict]] = []
        self.lock = threading.Lock()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/v1"


class Handler(BaseHTTPRequestHandler):
    server: FakeVlm

    def do_POST(self) -> None:  # noqa: N802 (http.server's name)
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        with self.server.lock:
            self.server.requests.append((self.path, {k.lower(): v for k, v in self.headers.items()}, body))
        reply = {
            "choices": [{"message": {"content": self.server.answer}, "finish_reason": "stop"}],
            "usage": {"completion_tokens": 12},
        }
        data = json.dumps(reply).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server(monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeVlm]:
    monkeypatch.setenv("VIGIL_VLM_API_KEY", "sk-test-key")
    srv = FakeVlm()
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def monitor(server: FakeVlm, **kwargs: object) -> vigil.VlmMonitor:
    return vigil.VlmMonitor(
        backend="openai", base_url=server.url, model="fake-vlm", max_requests=50, **kwargs
    )


def frame(i: int) -> np.ndarray:
    img = np.zeros((32, 48, 3), dtype=np.uint8)
    img[:, : i + 1] = 200
    return img


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def images(body: dict) -> list[bytes]:
    out = []
    for message in body["messages"]:
        content = message["content"]
        for part in content if isinstance(content, list) else []:
            if part.get("type") == "image_url":
                url = part["image_url"]["url"]
                assert url.startswith("data:image/png;base64,")
                out.append(base64.b64decode(url.split(",", 1)[1]))
    return out


def test_the_monitor_queries_on_its_schedule_with_the_key_and_the_frames(server: FakeVlm) -> None:
    mon = monitor(server, every_inference_steps=2, end_query=True)
    got = []
    for i in range(5):
        got += mon.observe(frame(i))
    got += mon.finish()
    got += mon.wait(30)
    # Queries at steps 2 and 4 (every 2), none again at the end (step 4 was just queried).
    assert sorted(v["inference_step"] for v in got) == [2, 4]
    assert all(v["failure"] for v in got)
    assert {v["answers"][0]["outcome"] for v in got} == {"failure"}
    assert len(server.requests) == 2
    # The workers send the two queries concurrently: the first one is the one with fewer frames.
    path, headers, body = min(server.requests, key=lambda r: len(images(r[2])))
    assert path == "/v1/chat/completions"
    assert headers["authorization"] == "Bearer sk-test-key"
    assert body["model"] == "fake-vlm"
    # The video of the first query: every frame so far, each our array as a PNG.
    shown = images(body)
    assert len(shown) == 3 and {png_size(p) for p in shown} == {(48, 32)}
    pixels = zlib.decompress(b"".join(_idat(shown[-1])))
    assert len(pixels) == 32 * (1 + 48 * 3)
    # The key is never shown.
    assert "sk-test-key" not in json.dumps(mon.describe())
    assert mon.model_name.endswith("fake-vlm") and mon.faults == 0


def _idat(png: bytes) -> Iterator[bytes]:
    pos = 8
    while pos < len(png):
        (length,) = struct.unpack(">I", png[pos : pos + 4])
        kind = png[pos + 4 : pos + 8]
        if kind == b"IDAT":
            yield png[pos + 8 : pos + 8 + length]
        pos += 12 + length


def test_ok_answers_are_not_failures_and_unparseable_ones_are_counted(server: FakeVlm) -> None:
    server.answer = "Looks fine.\nOverall assessment: ok"
    mon = monitor(server, at_fractions=[0.0], end_query=False)
    mon.observe(frame(0))
    [v] = mon.wait(30)
    assert not v["failure"] and v["trigger"] == "fraction"
    server.answer = "I cannot tell."
    mon.reset()
    mon.observe(frame(1))
    [v] = mon.wait(30)
    assert v["answers"][0]["outcome"] == "unparseable" and not v["failure"]
    assert mon.faults == 1


def test_sentinel_alarms_on_the_vlm_or_on_stac(server: FakeVlm) -> None:
    rng = np.random.default_rng(0)
    steps = [rng.normal(size=(8, H, A)).astype(np.float32) for _ in range(4)]
    never = vigil.StacDetector.from_config(horizon=H, execution_horizon=K, action_dim=A)
    mon = monitor(server, every_inference_steps=1, end_query=False)
    sentinel = vigil.Sentinel(never, mon)
    assert sentinel.has_vlm
    with pytest.raises(RuntimeError, match="moved into a vigil.Sentinel"):
        mon.observe(frame(0))
    first = sentinel.observe(steps[0], frame(0))
    assert first.alarm is None and first.stac.score is None
    sentinel.observe(steps[1], frame(1))  # queries (every step from step 1)
    sentinel.finish()
    sentinel.wait(30)
    assert sentinel.alarm is not None and sentinel.alarm[0] == "vlm"
    sentinel.reset()
    assert sentinel.alarm is None
    # STAC alone at threshold 0 alarms at the first scored step.
    eager = vigil.StacDetector.from_config(
        horizon=H, execution_horizon=K, action_dim=A, threshold=0.0
    )
    stac_only = vigil.Sentinel(eager)
    assert not stac_only.has_vlm
    stac_only.observe(steps[0])
    v = stac_only.observe(steps[1])
    assert (v.alarm, v.alarm_step) == ("stac", 1) and v.stac.alarm and v.vlm == []


def test_joint_calibration_loads_and_runs_stac_at_its_threshold(repo: Path) -> None:
    path = repo / "crates" / "monitor" / "tests" / "fixtures" / "golden" / "joint" / "joint-stac-mmd.json"
    joint = vigil.JointCalibration.load(path)
    assert 0 < joint.delta < 1 and joint.stac.score_name == "stac-mmd"
    sentinel = vigil.Sentinel.joint(path)
    assert sentinel.threshold == joint.stac_threshold
    assert isinstance(joint.vlm(), dict)


def test_bad_frames_and_settings_are_value_errors(server: FakeVlm, tmp_path: Path) -> None:
    mon = monitor(server, end_query=False, at_fractions=[])
    with pytest.raises(ValueError, match=r"frame: expected a uint8 numpy array of shape \[H, W, C\]"):
        mon.observe(np.zeros((4, 4, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="frame: expected 3 \\(RGB\\) or 4 \\(RGBA\\) channels"):
        mon.observe(np.zeros((4, 4, 2), dtype=np.uint8))
    with pytest.raises(ValueError, match="frame: expected PNG bytes"):
        mon.observe(b"GIF89a....")
    with pytest.raises(ValueError, match="backend"):
        vigil.VlmMonitor(backend="no-such-backend")
    with pytest.raises(ValueError, match="templates"):
        monitor(server, templates=["no-such-template"])
    with pytest.raises(ValueError, match="frame_stride"):
        monitor(server, frame_stride=0)
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        vigil.VlmMonitor(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[monitor]\nno_such_field = 1\n")
    with pytest.raises(ValueError, match="bad.toml"):
        vigil.VlmMonitor(bad)
    # A configuration file, overridden by keywords.
    good = tmp_path / "vlm.toml"
    good.write_text(f'[backend]\nbackend = "openai"\nbase_url = "{server.url}"\nmodel = "from-file"\n')
    assert vigil.VlmMonitor(good).model_name.endswith("from-file")
    assert vigil.VlmMonitor(good, model="override").model_name.endswith("override")
