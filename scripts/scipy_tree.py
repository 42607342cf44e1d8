#!/usr/bin/env python3
"""Solve gracenav's exported gracefully-prepares graph with scipy.

Reads the JSON written by `navd bench` (CSR arrays, edge weights, the goal
node and gracenav's own costs to go), runs scipy.sparse.csgraph.dijkstra from
the goal over the reversed graph, and prints the median time of the Dijkstra
call and the largest difference from gracenav's costs. Installs numpy and
scipy with pip if they are missing.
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

    with open(path) as f:
        g = json.load(f)
    n = len(g["indptr"]) - 1
    forward = csr_matrix((np.array(g["data"], dtype=float),
                          np.array(g["indices"], dtype=np.int32),
                          np.array(g["indptr"], dtype=np.int32)), shape=(n, n))
    # Cost to go: shortest paths *to* the goal = from the goal on reversed edges.
    reverse = forward.transpose().tocsr()
    goal = g["goal"]
    times = []
    for _ in range(max(1, g.get("runs", 9))):
        t = time.perf_counter()
        dist = dijkstra(reverse, directed=True, indices=goal)
        times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    ours = np.array([np.inf if c is None else c for c in g["costs"]])
    finite = np.isfinite(ours)
    same_reachable = bool(np.array_equal(finite, np.isfinite(dist)))
    diff = float(np.max(np.abs(ours[finite] - dist[finite]))) if finite.any() else 0.0
    print(json.dumps({"dijkstra_ms": times[len(times) // 2], "max_abs_cost_difference": diff,
                      "same_reachable": same_reachable, "nodes": n, "edges": int(forward.nnz)}))


if __name__ == "__main__":
    main(sys.argv[1])
