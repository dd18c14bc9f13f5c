"""Bounded shortest paths between section ends, precomputed once per network (scipy.sparse.csgraph).

Nodes are the network's nodes; arcs are sections (weight = length; of parallel sections between
the same two nodes the shortest is kept). Dijkstra runs from every section end node with a
``limit`` of ``radius_m``; all finite (source, target) pairs are stored in one sorted int64 key
array so that the matcher looks up (B, C, C) candidate pairs with one ``np.searchsorted``.
The predecessor node is stored too, for the (rare) path reconstructions of the crossing logic.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph


class SectionGraph:
    def __init__(self, seg, radius_m: float = 800.0, chunk: int = 256) -> None:
        self.seg = seg
        self.radius_m = float(radius_m)
        N = seg.network.n_nodes
        self.n_nodes = N
        a, b, L = seg.sec_start, seg.sec_end, seg.sec_length
        keep = a != b
        a, b, L, sid = a[keep], b[keep], L[keep], np.nonzero(keep)[0]
        order = np.lexsort((L, b, a))
        a, b, L, sid = a[order], b[order], L[order], sid[order]
        first = np.ones(len(a), bool)
        first[1:] = (a[1:] != a[:-1]) | (b[1:] != b[:-1])
        a, b, L, sid = a[first], b[first], L[first], sid[first]
        # (u, v) -> shortest section u->v, for path reconstruction
        self._arc_key = a * N + b
        self._arc_sec = sid
        G = sparse.csr_matrix((np.maximum(L, 1e-3), (a, b)), shape=(N, N))
        sources = np.unique(seg.sec_end)
        keys, dist, pred = [], [], []
        for i in range(0, len(sources), chunk):
            src = sources[i:i + chunk]
            d, p = csgraph.dijkstra(G, directed=True, indices=src, limit=self.radius_m, return_predecessors=True)
            r, c = np.nonzero(np.isfinite(d))
            keys.append(src[r].astype(np.int64) * N + c)
            dist.append(d[r, c])
            pred.append(p[r, c])
        k = np.concatenate(keys) if keys else np.zeros(0, np.int64)
        o = np.argsort(k)
        self.keys = k[o]
        self.dist = np.concatenate(dist)[o] if dist else np.zeros(0)
        self.pred = np.concatenate(pred)[o].astype(np.int64) if pred else np.zeros(0, np.int64)

    @property
    def nbytes(self) -> int:
        return self.keys.nbytes + self.dist.nbytes + self.pred.nbytes

    def lookup(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """Shortest network distance src -> dst (node arrays, any shape); inf beyond the radius."""
        q = np.asarray(src, np.int64) * self.n_nodes + np.asarray(dst, np.int64)
        i = np.searchsorted(self.keys, q)
        i = np.minimum(i, len(self.keys) - 1)
        hit = self.keys[i] == q if len(self.keys) else np.zeros(q.shape, bool)
        return np.where(hit, self.dist[i] if len(self.keys) else 0.0, np.inf)

    def _pred(self, src: int, dst: int) -> int:
        q = src * self.n_nodes + dst
        i = int(np.searchsorted(self.keys, q))
        if i >= len(self.keys) or self.keys[i] != q:
            return -9999
        return int(self.pred[i])

    def path_sections(self, src: int, dst: int) -> list[int] | None:
        """Sections on the shortest path from node src to node dst ([] if equal; None if unknown)."""
        if src == dst:
            return []
        out = []
        v = dst
        for _ in range(10000):
            p = self._pred(src, v)
            if p < 0:
                return None
            j = int(np.searchsorted(self._arc_key, p * self.n_nodes + v))
            out.append(int(self._arc_sec[j]))
            if p == src:
                return out[::-1]
            v = p
        return None
