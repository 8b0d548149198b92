"""A few speed rows for comparing two versions of the code in interleaved runs (issue 20).

    (cd OLD && .venv/bin/python -m dea_twin.bench.speed_rows)   # then the new tree, in turns

Prints one JSON line: Twin.update at N = 3 over 200 small moves [us per solve], the 50 ms
step response at N = 3 and N = 100 [ms], Twin.advance(1 ms) with a held command [us per
call]; each the best of a few repeats. It imports only public names that every version
since issue 19 has, so the same file runs on the old tree (copy it there).
"""
import json
import math
import time

import numpy as np
from pathlib import Path

import dea_twin
from dea_twin import load_scene

CONFIG = Path(__file__).resolve().parents[2] / 'config'
S, D = str(CONFIG / 'three_taxel.yaml'), str(CONFIG / 'three_taxel_dynamic.yaml')


def best(f, n):
    b = math.inf
    for _ in range(n):
        t0 = time.perf_counter(); f(); b = min(b, time.perf_counter() - t0)
    return b
out = {}
tw = dea_twin.Twin(load_scene(S))
acts = [np.array([0.0, a, 0.0]) for a in np.linspace(0, 1, 200)]
def upd():
    for a in acts: tw.update(activation=a)
out['update_us'] = best(upd, 7) / len(acts) * 1e6
dt = dea_twin.Twin(load_scene(D))
t = np.linspace(0, 0.05, 51)
def sim():
    dt.state = dt.reference; dt.simulate(t, voltage=[0, 3000.0, 0])
out['simulate50_N3_ms'] = best(sim, 9) * 1e3
d100 = dea_twin.Twin(load_scene(D, taxels=100))
def sim100():
    d100.state = d100.reference; d100.simulate(t, voltage=np.full(100, 3000.0))
out['simulate50_N100_ms'] = best(sim100, 3) * 1e3
def held():
    tw2 = dea_twin.Twin(load_scene(D)); tw2.advance(1e-3, voltage=[0, 3000.0, 0])
    t0 = time.perf_counter()
    for _ in range(300): tw2.advance(1e-3, voltage=[0, 3000.0, 0])
    return (time.perf_counter() - t0) / 300 * 1e6
out['advance_held_us'] = min(held() for _ in range(3))
print(json.dumps(out))
