#!/usr/bin/env python3
"""Solve gracenav's exported gracefully-prepares graph with scipy.

Reads the directory written by `navd bench`: raw little-endian CSR arrays
(indptr.u32, indices.u32, data.f64 edge weights), gracenav's own costs to go
(costs.f64, inf where unreachable) and meta.json (goal node, runs); runs
scipy.sparse.csgraph.dijkstra from the goal over the reversed graph, and
prints the median time of the Dijkstra call and the largest difference from
gracenav's costs. Installs numpy and scipy with pip if they are missing.
"""
import json
import subprocess
import sys
import time


def ensure(*modules):
    missing = []
    for m in modules:
        try:
            __import__(m)
        except ImportError:
            missing.append(m)
    if missing:
        subprocess.check_call([sys.executable, "-m", "pip", "install", "--quiet", *missing],
                              stdout=sys.stderr)


def main(path):
    ensure("numpy", "scipy")
    import numpy as np
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    import os
    with open(os.path.join(path, "meta.json")) as f:
        g = json.load(f)
    read = lambda name, dtype: np.fromfile(os.path.join(path, name), dtype=dtype)
    indptr = read("indptr.u32", "<u4").astype(np.int64)
    n = len(indptr) - 1
    forward = csr_matrix((read("data.f64", "<f8"), read("indices.u32", "<u4").astype(np.int32), indptr),
                         shape=(n, n))
    # Cost to go: shortest paths *to* the goal = from the goal on reversed edges.
    reverse = forward.transpose().tocsr()
    goal = g["goal"]
    times = []
    for _ in range(max(1, g.get("runs", 9))):
        t = time.perf_counter()
        dist = dijkstra(reverse, directed=True, indices=goal)
        times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    ours = read("costs.f64", "<f8")
    finite = np.isfinite(ours)
    same_reachable = bool(np.array_equal(finite, np.isfinite(dist)))
    diff = float(np.max(np.abs(ours[finite] - dist[finite]))) if finite.any() else 0.0
    print(json.dumps({"dijkstra_ms": times[len(times) // 2], "max_abs_cost_difference": diff,
                      "same_reachable": same_reachable, "nodes": n, "edges": int(forward.nnz)}))


if __name__ == "__main__":
    main(sys.argv[1])
