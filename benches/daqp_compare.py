"""DAQP's half of benches/daqp_compare.rs: the same QP sequence, the same repetitions, the times as JSON on stdout.

Reads the sequence the Rust bench wrote (H and G fixed, f and b per QP, an absent bound as null)
and solves it in order REPS times with DAQP, warm (each solve marks the previous solution's
active constraints with sense = 1, DAQP's warm start) and cold (sense = 0). For each QP it keeps
the median over the repetitions of DAQP's own solve time, of its setup plus solve time (the
Python interface sets the problem up on every call) and of the whole Python call. Run by the
bench; by hand: `python benches/daqp_compare.py target/daqp/qps.json`.
"""

import json
import sys
import time
from importlib.metadata import version

import daqp
import numpy as np


def main(path):
    doc = json.load(open(path))
    reps = doc["reps"]
    h = np.array(doc["h"], dtype=np.float64)
    g = np.array(doc["g"], dtype=np.float64)
    m = g.shape[0]
    steps = [
        # An absent bound is DAQP's infinity (1e30).
        (np.array(s["f"], dtype=np.float64), np.array([1e30 if v is None else v for v in s["b"]], dtype=np.float64))
        for s in doc["steps"]
    ]
    lower = np.full(m, -1e30)

    def run(warm):
        solve = [[] for _ in steps]
        total = [[] for _ in steps]
        call = [[] for _ in steps]
        z = [None] * len(steps)
        for _ in range(reps):
            sense = np.zeros(m, dtype=np.int32)
            for i, (f, b) in enumerate(steps):
                s = sense.copy() if warm else np.zeros(m, dtype=np.int32)
                t = time.perf_counter()
                x, _, flag, info = daqp.solve(h, f, g, b, lower, s)
                call[i].append((time.perf_counter() - t) * 1e6)
                if flag != 1:
                    raise SystemExit(f"DAQP did not solve QP {i}: exitflag {flag}")
                solve[i].append(info["solve_time"] * 1e6)
                total[i].append((info["setup_time"] + info["solve_time"]) * 1e6)
                z[i] = x
                if warm:
                    sense = np.where(np.abs(info["lam"]) > 0, 1, 0).astype(np.int32)
        med = lambda rows: [float(np.median(r)) for r in rows]
        return med(solve), med(total), med(call), z

    warm_solve, warm_total, warm_call, z = run(True)
    cold_solve, cold_total, _, _ = run(False)
    # The answers at DAQP's default tolerances differ from a tight solve by up to about 1e-4
    # here (rows of norm up to about 1.6e3); a solve at 1e-9, untimed, is the one compared.
    z_tight = []
    for f, b in steps:
        x, _, flag, _ = daqp.solve(h, f, g, b, lower, np.zeros(m, dtype=np.int32), primal_tol=1e-9, dual_tol=1e-9)
        if flag != 1:
            raise SystemExit(f"DAQP did not solve a QP at tolerance 1e-9: exitflag {flag}")
        z_tight.append(x)
    json.dump(
        {
            "version": version("daqp"),
            "warm_solve_us": warm_solve,
            "warm_total_us": warm_total,
            "warm_call_us": warm_call,
            "cold_solve_us": cold_solve,
            "cold_total_us": cold_total,
            "z": [list(map(float, x)) for x in z],
            "z_tight": [list(map(float, x)) for x in z_tight],
        },
        sys.stdout,
    )


if __name__ == "__main__":
    main(sys.argv[1])
