"""Cost of authentication and access control: a query round trip (a worker asking the work queue) with
and without zenoh's user/password authentication and the run's ACL, two processes on loopback.

    .venv/bin/python benchmarks/bench_auth.py [--n 3000]

The client runs in a child process (as a worker does); the queryable in this one (as the coordinator).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from nodes import access  # noqa: E402
from nodes.runtime import free_port, session_config  # noqa: E402

RUN = "bench"


def _client(ep, auth, n, out):
    conf = session_config("client", connect=[ep])
    if auth is not None:
        access.apply_client_auth(conf, auth)
    s = zenoh.open(conf)
    key = f"kust/{RUN}/work/screener"
    payload = b"x" * 120
    times = []
    for i in range(n + 200):
        t0 = time.perf_counter()
        got = [r for r in s.get(key, payload=payload, timeout=2.0) if r.ok is not None]
        dt = time.perf_counter() - t0
        if got and i >= 200:  # the first 200: warm-up
            times.append(dt)
    s.close()
    out.put(times)


def measure(with_auth: bool, n: int) -> list:
    ep = f"tcp/127.0.0.1:{free_port()}"
    conf = session_config("router", listen=[ep])
    creds = access.make_credentials(RUN, {"coordinator": "coordinator", "w1": "screener"})
    ra = None
    if with_auth:
        ra = access.RouterAuth(json.loads(access.env_value(creds, "coordinator")))
        ra.apply(conf)
    router = zenoh.open(conf)
    if ra is not None:
        ra.cleanup()
    q = router.declare_queryable(f"kust/{RUN}/work/*", lambda query: query.reply(query.key_expr, b"y" * 300))
    out = mp.get_context("spawn").Queue()
    p = mp.get_context("spawn").Process(target=_client, args=(ep, creds.user("w1") if with_auth else None, n, out))
    p.start()
    times = out.get(timeout=600)
    p.join(30)
    q.undeclare()
    router.close()
    return times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=3000)
    args = ap.parse_args(argv)
    rows = {}
    for rep in range(2):  # interleaved: the machine is noisy
        for with_auth in (False, True):
            rows.setdefault(with_auth, []).extend(measure(with_auth, args.n))
    for with_auth, t in rows.items():
        t = sorted(t)
        print(f"{'auth + ACL' if with_auth else 'no auth   '}  n {len(t)}  median {1e6 * statistics.median(t):7.1f} us"
              f"  p90 {1e6 * t[int(0.9 * len(t))]:7.1f} us  p99 {1e6 * t[int(0.99 * len(t))]:7.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
