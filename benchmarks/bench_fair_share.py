"""Issue 22, item 4's figures: validation under a wall-clock limit, fair across clients.

Against one `cw-server serve` subprocess (no authentication, `--validators 2`,
`--validate-timeout-s LIMIT`, no spare session workers), with the hand-built graphs of the
tests (tests/model/onnx_graphs.py):

  * kill time: seconds from `submit` to its refusal for a 10^12-trip Loop and for one
    8192^3 MatMul (a single node, which onnxruntime's terminate flag cannot stop), each
    against LIMIT;
  * wait behind a slow one: client A submits the Loop, then client B a valid graph; B's
    seconds to its reply, and whether it came before A's;
  * memory: the summed RSS of the validator processes, idle before and after validating a
    large valid model (two 60 MiB weights), and the largest seen meanwhile;
  * a NaN model: its job's state, restarts and seconds from submit to failed.

Run from the repository root:  .venv/bin/python benchmarks/bench_fair_share.py [--limit 10]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cw_client.shared.protocol import pack, request, unpack  # noqa: E402
from cw_server.model.onnx.format import ENCODER, PREDICTOR  # noqa: E402
from cw_server.service.launcher import ServerProcess  # noqa: E402
from tests.model import onnx_graphs  # noqa: E402
from tests.service.wire import Raw, new_id, session_workers, upload, wait_children_idle, wait_job  # noqa: E402

SLICE = {"pairs_per_offset": 1, "offsets": [12]}


def archive(folder: Path, name: str, encoder=None, **changes) -> bytes:
    graphs = None if encoder is None else {ENCODER: encoder, PREDICTOR: onnx_graphs.predictor()}
    return Path(onnx_graphs.archive(folder / f"{name}.tar", graphs, **changes)).read_bytes()


def rss_mib(pids: list[int]) -> float:
    total = 0
    for pid in pids:
        try:
            lines = Path(f"/proc/{pid}/status").read_text().splitlines()
        except OSError:
            continue
        total += next((int(line.split()[1]) for line in lines if line.startswith("VmRSS")), 0)
    return total / 1024


def timed_submit(server: ServerProcess, data: bytes, task: str = "insertion_usb") -> tuple[float, dict]:
    with Raw(server.address) as raw:
        upload_id = upload(raw, data)
        start = time.monotonic()
        reply = raw.call("submit", {"upload": upload_id, "task": task, **SLICE}, timeout_ms=600_000)
        return time.monotonic() - start, reply


def cancel(server: ServerProcess, reply: dict) -> None:
    if reply["ok"]:
        with Raw(server.address) as raw:
            raw.ok("cancel", {"job": reply["body"]["job"]})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=float, default=10.0, help="--validate-timeout-s of the server")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="fair-share-"))
    graphs = {"valid": archive(folder, "valid"), "loop": archive(folder, "loop", onnx_graphs.runaway_encoder()),
              "matmul": archive(folder, "matmul", onnx_graphs.slow_matmul_encoder()),
              "large": archive(folder, "large", onnx_graphs.heavy_encoder()),
              "nan": archive(folder, "nan", onnx_graphs.nan_on_data_encoder(), task="insertion_power")}
    figures: dict = {"limit_s": args.limit}
    with ServerProcess(folder / "state", "--spare-workers", "0", "--validators", "2",
                       "--validate-timeout-s", str(args.limit)) as server:
        pid = server.process.pid
        for name in ("loop", "matmul"):
            wait_children_idle(pid)
            seconds, reply = timed_submit(server, graphs[name])
            figures[f"{name}_refused_after_s"] = round(seconds, 2)
            figures[f"{name}_error"] = reply.get("error", {}).get("message")
        wait_children_idle(pid)
        with Raw(server.address) as setup:
            slow, valid = upload(setup, graphs["loop"]), upload(setup, graphs["valid"])
        with Raw(server.address, dealer=True) as a, Raw(server.address, dealer=True) as b:
            a.send_bytes(pack(request("submit", {"upload": slow, "task": "insertion_usb", **SLICE},
                                      request_id=new_id("slow"))))
            a.send_bytes(pack(request("ping", request_id=new_id("ping"))))
            a.receive_frame()  # the ping: A's submit is in
            start = time.monotonic()
            b.send_bytes(pack(request("submit", {"upload": valid, "task": "insertion_usb", **SLICE},
                                      request_id=new_id("valid"))))
            answer = unpack(b.receive_frame(600_000))
            figures["second_client_waited_s"] = round(time.monotonic() - start, 2)
            figures["second_client_answered_first"] = a.socket.poll(0) == 0
            cancel(server, answer)
            a.receive_frame(600_000)
        wait_children_idle(pid)
        figures["validators_idle_rss_mib"] = round(rss_mib(session_workers(pid)), 1)
        with Raw(server.address) as raw:
            upload_id = upload(raw, graphs["large"])
            raw.send_bytes(pack(request("submit", {"upload": upload_id, "task": "insertion_usb", **SLICE},
                                        request_id=new_id("large"))))
            peak = 0.0
            while not raw.socket.poll(100):
                peak = max(peak, rss_mib(session_workers(pid)))
            cancel(server, unpack(raw.receive_frame()))
        figures["validators_peak_rss_mib"] = round(peak, 1)
        wait_children_idle(pid)
        figures["validators_rss_after_large_mib"] = round(rss_mib(session_workers(pid)), 1)
        start = time.monotonic()
        _, reply = timed_submit(server, graphs["nan"], task="insertion_power")
        with Raw(server.address) as raw:
            status = wait_job(raw, reply["body"]["job"], timeout_s=600)
        figures["nan_job"] = {"state": status["state"], "restarts": status["restarts"],
                              "seconds_to_failed": round(time.monotonic() - start, 1), "message": status["message"]}
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
