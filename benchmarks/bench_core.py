"""Speed of kust's hot kernels (Kepler, Lambert, ephemerides), one core and all cores, and numba compile
time on a cold and a warm cache; pykep 3 side by side when a Python with pykep is available.

    python benchmarks/bench_core.py [--n 20000] [--repeat 7] [--pykep-python PATH] [--json OUT.json]

pykep runs in a subprocess of its own interpreter (``--pykep-python``, or $KUST_PYKEP_PYTHON; it must not
share a process with numba/heyoka, and it lives in a separate venv so it never becomes a kust dependency).
The worker half of this file (``--pykep-worker``) imports only numpy and pykep.

Not collected by pytest (the file name does not start with ``test_``); figures are reported, not asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MU_SUN = 1.32712440018e11
AU = 1.49597870691e8
DAY = 86400.0


# ------------------------------------------------------------------------------------------- problems
def nea_positions(rng, n):
    """Heliocentric positions like near-Earth asteroids': |r| in 0.8-1.3 AU, latitude within +-0.15 rad."""
    lon = rng.uniform(0.0, 2 * np.pi, n)
    lat = rng.uniform(-0.15, 0.15, n)
    rn = rng.uniform(0.8, 1.3, n) * AU
    return np.column_stack([rn * np.cos(lat) * np.cos(lon), rn * np.cos(lat) * np.sin(lon), rn * np.sin(lat)])


def make_problems(n, seed=2015):
    rng = np.random.default_rng(seed)
    r1, r2 = nea_positions(rng, n), nea_positions(rng, n)
    tof_single = rng.uniform(20.0, 200.0, n) * DAY
    r1m, r2m = nea_positions(rng, n), nea_positions(rng, n)
    tof_multi = rng.uniform(300.0, 700.0, n) * DAY
    # Kepler: NEA-like orbits (elliptic), states from a Lambert-free construction
    rk = nea_positions(rng, n)
    rkn = np.linalg.norm(rk, axis=1)
    vcirc = np.sqrt(MU_SUN / rkn)
    t = np.cross(np.array([0.0, 0.0, 1.0]), rk)
    t /= np.linalg.norm(t, axis=1)[:, None]
    vk = t * (vcirc * rng.uniform(0.8, 1.25, n))[:, None] + rng.normal(0.0, 3.0, (n, 3))
    dtk = rng.uniform(-400.0, 400.0, n) * DAY
    return dict(r1=r1, r2=r2, tof=tof_single, r1m=r1m, r2m=r2m, tofm=tof_multi, rk=rk, vk=vk, dtk=dtk)


def timeit(fn, repeat):
    """Median and minimum wall time of fn() over ``repeat`` runs (after one warm-up run)."""
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.min(ts))


# ------------------------------------------------------------------------------------------- pykep worker
def pykep_worker(inp, out, repeat):
    """Runs under the pykep interpreter: times pykep's Lambert and propagate_lagrangian, saves results."""
    import pykep as pk

    d = dict(np.load(inp))
    res = {}
    n = d["r1"].shape[0]

    def single():
        v1 = np.empty((n, 3))
        for k in range(n):
            lp = pk.lambert_problem(r0=d["r1"][k], r1=d["r2"][k], tof=d["tof"][k], mu=MU_SUN, cw=False, multi_revs=0)
            v1[k] = lp.v0[0]
        return v1

    def multi():
        v1 = np.full((n, 5, 3), np.nan)
        for k in range(n):
            lp = pk.lambert_problem(r0=d["r1m"][k], r1=d["r2m"][k], tof=d["tofm"][k], mu=MU_SUN, cw=False, multi_revs=2)
            sols = lp.v0
            v1[k, : len(sols)] = sols
        return v1

    def kep():
        r = np.empty((n, 3))
        v = np.empty((n, 3))
        for k in range(n):
            rr, vv = pk.propagate_lagrangian(rv=[d["rk"][k], d["vk"][k]], tof=d["dtk"][k], mu=MU_SUN, stm=False)
            r[k] = rr
            v[k] = vv
        return r, v

    def kep_stm():
        phi = np.empty((n, 6, 6))
        for k in range(n):
            _, phi[k] = pk.propagate_lagrangian(rv=[d["rk"][k], d["vk"][k]], tof=d["dtk"][k], mu=MU_SUN, stm=True)
        return phi

    for name, fn in (("lambert_single", single), ("lambert_multi", multi), ("kepler", kep), ("kepler_stm", kep_stm)):
        res[name + "_time"] = np.array(timeit(fn, repeat))
    res["lambert_single_v1"] = single()
    res["lambert_multi_v1"] = multi()
    res["kepler_r"], res["kepler_v"] = kep()
    res["kepler_stm"] = kep_stm()
    res["version"] = np.array(getattr(pk, "__version__", "?"))
    np.savez(out, **res)
    sys.stdout.flush()
    os._exit(0)  # pykep occasionally aborts at interpreter exit; the results are already on disk


def run_pykep(python, problems, repeat):
    with tempfile.TemporaryDirectory() as tmp:
        inp, out = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(inp, **problems)
        cmd = [python, os.path.abspath(__file__), "--pykep-worker", str(inp), str(out), "--repeat", str(repeat)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        if not out.exists():
            return None, (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        return dict(np.load(out)), None


# ------------------------------------------------------------------------------------------- compile time
_COMPILE_SNIPPET = r"""
import time, numpy as np
t0 = time.perf_counter()
from kust import kepler, lambert, bodies
t1 = time.perf_counter()
r1 = np.array([[1.5e8, 0.0, 0.0]]); r2 = np.array([[0.0, 1.6e8, 1e6]]); v = np.array([[0.0, 30.0, 0.0]])
lambert.izzo2015(r1, r2, 1e7, 1.32712440018e11, max_revs=1, parallel=False)
lambert.izzo2015(r1, r2, 1e7, 1.32712440018e11, max_revs=1, parallel=True)
t2 = time.perf_counter()
kepler.propagate_batch(r1, v, 1e6, 1.32712440018e11, parallel=False)
kepler.propagate_batch(r1, v, 1e6, 1.32712440018e11, parallel=True)
kepler.propagate_batch(r1, v, 1e6, 1.32712440018e11, stm=True, parallel=False)
kepler.propagate_batch(r1, v, 1e6, 1.32712440018e11, stm=True, parallel=True)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def compile_times():
    """(import, lambert first calls, kepler first calls) seconds on a fresh NUMBA_CACHE_DIR, then warm."""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("cold", "warm"):
            p = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET], env=env, capture_output=True, text=True, timeout=900)
            if p.returncode != 0:
                out[label] = p.stderr.strip().splitlines()[-1:]
                continue
            out[label] = [float(x) for x in p.stdout.split()]
    return out


# ------------------------------------------------------------------------------------------- main
def rel_diff(a, b):
    return np.linalg.norm(a - b, axis=-1) / np.linalg.norm(b, axis=-1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=20000, help="problems / states per batch (default 20000)")
    ap.add_argument("--repeat", type=int, default=7, help="timed repetitions, median reported (default 7)")
    ap.add_argument("--pykep-python", default=os.environ.get("KUST_PYKEP_PYTHON"), help="interpreter with pykep 3")
    ap.add_argument("--no-compile", action="store_true", help="skip the cold/warm compile measurement")
    ap.add_argument("--contention", action="store_true",
                    help="also time 2000- and n-problem Lambert batches while one busy process competes for the cores")
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--pykep-worker", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.pykep_worker:
        return pykep_worker(*args.pykep_worker, args.repeat)

    import numba

    from kust import bodies, kepler, lambert

    n, rep = args.n, args.repeat
    P = make_problems(n)
    fig = {"n": n, "repeat": rep, "cores": os.cpu_count(), "numba": numba.__version__,
           "threading_layer": None, "results": {}}
    R = fig["results"]
    ncores = numba.config.NUMBA_NUM_THREADS

    def record(name, per, fn, unit_count):
        med, mn = timeit(fn, rep)
        R[name] = {"median_us": med / unit_count * 1e6, "min_us": mn / unit_count * 1e6, "per": per}
        print(f"  {name:<44s} {med / unit_count * 1e6:8.3f} us/{per}  (min {mn / unit_count * 1e6:.3f})", flush=True)

    def variants(name, per, call):
        record(f"{name} serial kernel", per, lambda: call(False), n)
        for k in sorted({1, ncores}):
            numba.set_num_threads(k)
            record(f"{name} parallel kernel, {k} thread(s)", per, lambda: call(True), n)
        numba.set_num_threads(ncores)

    print(f"kust core benchmarks: n = {n}, median of {rep}, {os.cpu_count()} cores, numba {numba.__version__}")
    print("Lambert, zero revolutions (|r| 0.8-1.3 AU, tof 20-200 d):")
    variants("lambert single-rev", "solve",
             lambda par: lambert.izzo2015(P["r1"], P["r2"], P["tof"], MU_SUN, parallel=par))
    fig["threading_layer"] = numba.threading_layer()
    sres = lambert.izzo2015(P["r1"], P["r2"], P["tof"], MU_SUN)
    print("Lambert, up to 2 revolutions, all solutions (tof 300-700 d):")
    variants("lambert multi-rev (max_revs=2)", "problem",
             lambda par: lambert.izzo2015(P["r1m"], P["r2m"], P["tofm"], MU_SUN, max_revs=2, parallel=par))
    mres = lambert.izzo2015(P["r1m"], P["r2m"], P["tofm"], MU_SUN, max_revs=2)
    print("Kepler propagation (elliptic NEA-like states, dt within +-400 d):")
    variants("kepler propagate", "state", lambda par: kepler.propagate_batch(P["rk"], P["vk"], P["dtk"], MU_SUN, parallel=par))
    variants("kepler propagate + STM", "state",
             lambda par: kepler.propagate_batch(P["rk"], P["vk"], P["dtk"], MU_SUN, stm=True, parallel=par))
    kres = kepler.propagate_batch(P["rk"], P["vk"], P["dtk"], MU_SUN, stm=True)
    print("Per-call overhead (one problem / one state through the public wrappers):")
    for label, fn in (("izzo2015, 1 problem, max_revs=0", lambda: lambert.izzo2015(P["r1"][0], P["r2"][0], P["tof"][0], MU_SUN)),
                      ("izzo2015, 1 problem, max_revs=2", lambda: lambert.izzo2015(P["r1m"][0], P["r2m"][0], P["tofm"][0], MU_SUN, max_revs=2)),
                      ("kepler.propagate, 1 state", lambda: kepler.propagate(P["rk"][0], P["vk"][0], P["dtk"][0], MU_SUN))):
        med, mn = timeit(lambda: [fn() for _ in range(1000)], rep)
        R["overhead " + label] = {"median_us": med / 1000 * 1e6, "min_us": mn / 1000 * 1e6, "per": "call"}
        print(f"  {label:<44s} {med / 1000 * 1e6:8.3f} us/call  (min {mn / 1000 * 1e6:.3f})")

    # quality of the kust results on their own: re-propagation of the Lambert arcs
    rr, _ = kepler.propagate(P["r1"], sres.v1[:, 0], P["tof"], MU_SUN)
    reach = rel_diff(rr, P["r2"])
    ok = mres.ok
    reach_m = max(float(rel_diff(kepler.propagate(P["r1m"][ok[:, j]], mres.v1[ok[:, j], j], P["tofm"][ok[:, j]], MU_SUN)[0],
                                 P["r2m"][ok[:, j]]).max()) for j in range(5) if ok[:, j].any())
    R["quality"] = {
        "single_rev_ok": int(sres.ok.sum()), "single_rev_reach_rel_max": float(reach.max()),
        "single_rev_iterations_mean": float(sres.iterations.mean()), "single_rev_iterations_max": int(sres.iterations.max()),
        "multi_rev_solutions": int(ok.sum()), "multi_rev_columns_ok": ok.sum(axis=0).tolist(),
        "multi_rev_reach_rel_max": reach_m, "multi_rev_iterations_max": int(mres.iterations[ok].max()),
        "kepler_iterations_mean": float(kres.iterations.mean()), "kepler_iterations_max": int(kres.iterations.max()),
    }
    print(f"  single-rev: {sres.ok.sum()}/{n} solved, re-propagation reaches r2 to {reach.max():.2e} relative, "
          f"iterations mean {sres.iterations.mean():.2f} max {sres.iterations.max()}")
    print(f"  multi-rev: {ok.sum()} solutions (per column {ok.sum(axis=0).tolist()}), reach {reach_m:.2e}, "
          f"max iterations {mres.iterations[ok].max()}")

    if args.contention:
        print(f"Contended cores (one busy process alongside; OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}):")
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            time.sleep(0.3)
            for m in sorted({min(2000, n), n}):
                for par in (False, True):
                    med, mn = timeit(lambda: lambert.izzo2015(P["r1"][:m], P["r2"][:m], P["tof"][:m], MU_SUN, parallel=par), rep)
                    label = f"contended lambert {m} single-rev, {'parallel' if par else 'serial'}"
                    R[label] = {"median_us": med / m * 1e6, "min_us": mn / m * 1e6, "per": "solve"}
                    print(f"  {label:<44s} {med / m * 1e6:8.3f} us/solve  (min {mn / m * 1e6:.3f})")
        finally:
            hog.kill()
            hog.wait()

    print("Ephemerides via kust.bodies (owned elsewhere; measured only): all 1436 asteroids at one epoch")
    ast = bodies.load_gtoc4()
    idx = np.arange(len(ast))
    names = list(ast.names)
    for label, fn in (("BodySet.state_at(all rows, mjd)", lambda: ast.state_at(idx, 60000.0)),
                      ("bodies.state(all names, mjd)", lambda: bodies.state(names, 60000.0))):
        med, mn = timeit(fn, max(rep, 20))
        R["ephemeris " + label] = {"median_ms": med * 1e3, "min_ms": mn * 1e3}
        print(f"  {label:<44s} {med * 1e3:8.3f} ms  (min {mn * 1e3:.3f})")
    # the same states by kust.kepler from each body's epoch state (an alternative path)
    r0, v0 = ast.state_at(idx, ast.epoch_mjd)
    dt = (60000.0 - ast.epoch_mjd) * DAY
    med, mn = timeit(lambda: kepler.propagate_batch(r0, v0, dt, MU_SUN), max(rep, 20))
    R["ephemeris kepler.propagate_batch from epoch states"] = {"median_ms": med * 1e3, "min_ms": mn * 1e3}
    rb, _ = ast.state_at(idx, 60000.0)
    agree = float(rel_diff(kepler.propagate_batch(r0, v0, dt, MU_SUN).r, rb).max())
    print(f"  {'kepler.propagate_batch from epoch states':<44s} {med * 1e3:8.3f} ms  (min {mn * 1e3:.3f}); "
          f"agrees with bodies to {agree:.1e}")

    if not args.no_compile:
        print("numba compile (subprocess, fresh NUMBA_CACHE_DIR; then the same cache again):")
        ct = compile_times()
        R["compile_s"] = ct
        for label, v in ct.items():
            if isinstance(v, list) and len(v) == 3 and all(isinstance(x, float) for x in v):
                print(f"  {label}: import {v[0]:.2f} s, Lambert kernels {v[1]:.2f} s, Kepler kernels {v[2]:.2f} s")
            else:
                print(f"  {label}: failed: {v}")

    if args.pykep_python:
        print(f"pykep anchor ({args.pykep_python}, a Python loop over its C++ calls):")
        pk, err = run_pykep(args.pykep_python, P, rep)
        if pk is None:
            print(f"  pykep unavailable: {err}")
            R["pykep"] = {"error": str(err)}
        else:
            R["pykep"] = {"version": str(pk["version"])}
            for name, per in (("lambert_single", "solve"), ("lambert_multi", "problem"), ("kepler", "state"), ("kepler_stm", "state")):
                med, mn = pk[name + "_time"]
                R["pykep"][name + "_median_us"] = med / n * 1e6
                print(f"  pykep {name:<38s} {med / n * 1e6:8.3f} us/{per}  (min {mn / n * 1e6:.3f})")
            d1 = rel_diff(sres.v1[:, 0], pk["lambert_single_v1"])
            pm = pk["lambert_multi_v1"]
            both = ok & np.all(np.isfinite(pm), axis=2)
            dm = rel_diff(mres.v1[both], pm[both])
            only_k = int((ok & ~np.all(np.isfinite(pm), axis=2)).sum())
            only_p = int((~ok & np.all(np.isfinite(pm), axis=2)).sum())
            dk = rel_diff(kres.r, pk["kepler_r"])
            dkv = rel_diff(kres.v, pk["kepler_v"])
            # STM blocks in their own units (rr, rv, vr, vv): max |difference| / max |entry| per state and block
            dstm = np.zeros(n)
            for rows in (slice(0, 3), slice(3, 6)):
                for cols in (slice(0, 3), slice(3, 6)):
                    ref = pk["kepler_stm"][:, rows, cols]
                    blk = np.abs(kres.stm[:, rows, cols] - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))
                    dstm = np.maximum(dstm, blk)
            R["pykep"].update({
                "lambert_single_v1_rel_max": float(d1.max()), "lambert_single_v1_rel_p99": float(np.quantile(d1, 0.99)),
                "lambert_single_v1_rel_median": float(np.median(d1)),
                "lambert_single_above_1e-12": int((d1 > 1e-12).sum()),
                "lambert_multi_v1_rel_max": float(dm.max()), "lambert_multi_v1_rel_median": float(np.median(dm)),
                "lambert_multi_above_1e-12": int((dm > 1e-12).sum()),
                "lambert_multi_only_kust": only_k, "lambert_multi_only_pykep": only_p,
                "kepler_r_rel_max": float(dk.max()), "kepler_v_rel_max": float(dkv.max()),
                "kepler_stm_rel_max": float(dstm.max()),
            })
            print(f"  agreement, single-rev v1: max {d1.max():.1e}, p99 {np.quantile(d1, 0.99):.1e}, median "
                  f"{np.median(d1):.1e} relative; {(d1 > 1e-12).sum()} of {n} above 1e-12")
            print(f"  agreement, multi-rev v1 (all {both.sum()} common solutions): max {dm.max():.1e}, median "
                  f"{np.median(dm):.1e}; {(dm > 1e-12).sum()} above 1e-12; solutions only in kust {only_k}, only in pykep {only_p}")
            print(f"  agreement, Kepler: r {dk.max():.1e}, v {dkv.max():.1e}, STM {dstm.max():.1e} relative (max)")
            ratio = lambda a, b: R["pykep"][a] / R[b]["median_us"]
            par = f"parallel kernel, {ncores} thread(s)"
            print(f"  speed-up vs pykep ({ncores} threads / serial): Lambert single "
                  f"{ratio('lambert_single_median_us', 'lambert single-rev ' + par):.1f}x / "
                  f"{ratio('lambert_single_median_us', 'lambert single-rev serial kernel'):.1f}x, multi "
                  f"{ratio('lambert_multi_median_us', 'lambert multi-rev (max_revs=2) ' + par):.1f}x / "
                  f"{ratio('lambert_multi_median_us', 'lambert multi-rev (max_revs=2) serial kernel'):.1f}x, Kepler "
                  f"{ratio('kepler_median_us', 'kepler propagate ' + par):.1f}x / "
                  f"{ratio('kepler_median_us', 'kepler propagate serial kernel'):.1f}x")
    else:
        print("pykep anchor skipped (pass --pykep-python or set KUST_PYKEP_PYTHON)")

    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
