"""Compiled topology of validation's usual input (numba): an edge-manifold mesh whose
boundary vertices each start and end one boundary edge. One pass each for the face
components and the boundary loops, where the graph route builds several sparse matrices
(most of a small mesh's validation)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _root(parent, x):  # pragma: no cover - compiled
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@njit(cache=True)
def manifold_topology(faces, face_count, half_edges_by_edge, edge_start, n):  # pragma: no cover
    """Of an edge-manifold mesh (every ``face_count`` <= 2; ``faces`` (m, 3) int64 and the
    :class:`~.topology.EdgeTable` arrays): ``(ok, n_comp, labels, consistent, loops,
    loop_start)``.

    ``labels`` (m,) int32: the faces' components through two-face edges, numbered in order
    of their first face (as ``connected_components`` numbers them); ``consistent``: every
    two-face edge is walked both ways. ``loops`` holds the boundary loops one after the
    other, ``loop_start`` (L + 1,) their offsets: each walked along its half-edges from
    its least vertex, the loops in order of those. ``ok`` is False (and the loops empty)
    unless each boundary vertex starts one boundary edge and ends one: the caller's graph
    route then decides.
    """
    m = faces.shape[0]
    flat = faces.reshape(-1)
    parent = np.arange(m)
    consistent = True
    k = face_count.shape[0]
    nxt = np.full(n, -1, dtype=np.int64)
    ins = np.zeros(n, dtype=np.int64)
    ok = True
    for e in range(k):
        h1 = half_edges_by_edge[edge_start[e]]
        if face_count[e] == 2:
            h2 = half_edges_by_edge[edge_start[e] + 1]
            if flat[h1] == flat[h2]:
                consistent = False
            a, b = _root(parent, h1 // 3), _root(parent, h2 // 3)
            if a != b:
                if a < b:
                    parent[b] = a
                else:
                    parent[a] = b
        elif face_count[e] == 1:
            tail = flat[h1]
            head = flat[h1 - h1 % 3 + (h1 % 3 + 1) % 3]
            if nxt[tail] != -1:
                ok = False
            nxt[tail] = head
            ins[head] += 1
    labels = np.zeros(m, dtype=np.int32)
    number = np.full(m, -1, dtype=np.int64)
    count = 0
    for f in range(m):
        r = _root(parent, f)
        if number[r] == -1:
            number[r] = count
            count += 1
        labels[f] = number[r]
    for v in range(n):  # each boundary vertex ends exactly the one edge it starts
        if ins[v] != (1 if nxt[v] != -1 else 0):
            ok = False
    total = 0
    for v in range(n):
        if nxt[v] != -1:
            total += 1
    loops = np.zeros(total if ok else 0, dtype=np.int64)
    starts = np.zeros(total + 1 if ok else 1, dtype=np.int64)
    n_loops = 0
    if ok:
        seen = np.zeros(n, dtype=np.bool_)
        p = 0
        for v in range(n):
            if nxt[v] == -1 or seen[v]:
                continue
            w = v
            while not seen[w]:
                seen[w] = True
                loops[p] = w
                p += 1
                w = nxt[w]
            n_loops += 1
            starts[n_loops] = p
    return ok, count, labels, consistent, loops, starts[: n_loops + 1]
