"""Candidate road positions for many GPS fixes at once (cKDTree over densified section points).

The two directions of a two-way road share geometry, so only one of each twin pair is indexed and
the twin is added afterwards (offset ``L - s``): half the tree, twice the candidates for free.
Each hit is refined by an exact projection onto its polyline piece and the two neighbouring ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from busride.pipeline.network.geom import densify


class CandidateIndex:
    def __init__(self, seg, spacing_m: float = 10.0) -> None:
        self.seg = seg
        rev = seg.sec_reverse
        S = seg.n_sections
        primary = np.array([rev[s] < 0 or s < rev[s] for s in range(S)], bool)
        pts, sec, piece = [], [], []
        for s in np.nonzero(primary)[0]:
            xy, cum = seg.section_xy(s), seg.section_cum(s)
            p, c = densify(xy, spacing_m)
            pts.append(p)
            sec.append(np.full(len(c), s, np.int64))
            piece.append(np.clip(np.searchsorted(cum, c, side="right") - 1, 0, max(0, len(cum) - 2)))
        self.xy = np.concatenate(pts)
        self.sec = np.concatenate(sec)
        self.piece = np.concatenate(piece)
        self.tree = cKDTree(self.xy)
        self.n_pieces = np.diff(seg.sec_ptr) - 1
        # unit direction of every polyline piece (global vertex index -> piece starting there)
        d = np.diff(seg.sec_xy, axis=0, append=seg.sec_xy[-1:])
        n = np.hypot(d[:, 0], d[:, 1])
        self.piece_dir = d / np.where(n > 0, n, 1.0)[:, None]
        # a monotone global chainage to find the piece of (section, offset) with one searchsorted
        self.base = np.concatenate([[0.0], np.cumsum(seg.sec_length + 1.0)[:-1]])
        self.gcum = seg.sec_cum + np.repeat(self.base, np.diff(seg.sec_ptr))

    def direction(self, sec: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Unit travel direction (..., 2) of section ``sec`` at chainage ``off``."""
        seg = self.seg
        g = self.base[sec] + np.clip(off, 0.0, seg.sec_length[sec])
        i = np.searchsorted(self.gcum, g, side="right") - 1
        i = np.clip(i, seg.sec_ptr[sec], np.maximum(seg.sec_ptr[sec + 1] - 2, seg.sec_ptr[sec]))
        return self.piece_dir[i]

    def query(self, q: np.ndarray, radius_m: float, k: int | None = None, max_cand: int = 8, nb: Any = None):
        """Best candidates per fix: arrays (Q, max_cand*2) of section, chainage, distance (inf = none).
        ``nb``: the compiled kernels (kernels.py) for the refinement after the tree query; same results."""
        seg = self.seg
        Q = len(q)
        kk = min(k or 3 * max_cand, len(self.xy))
        d, j = self.tree.query(q, k=kk, distance_upper_bound=radius_m + 10.0)
        d = d.reshape(Q, kk)
        j = j.reshape(Q, kk)
        if nb is not None:
            return nb.refine_candidates(np.ascontiguousarray(q, float), d, j.astype(np.int64), self.sec, self.piece,
                                        self.n_pieces, seg.sec_ptr, seg.sec_xy, seg.sec_cum, seg.sec_reverse,
                                        seg.sec_length, float(radius_m), int(max_cand))
        ok = np.isfinite(d)
        j = np.where(ok, j, 0)
        s = self.sec[j]
        p0 = self.piece[j]
        # exact projection onto piece p of the hit and the piece before it (the piece after it
        # starts at a vertex, which is itself an indexed point)
        best_d = np.full((Q, kk), np.inf)
        best_c = np.zeros((Q, kk))
        for dp in (-1, 0):
            p = np.clip(p0 + dp, 0, np.maximum(self.n_pieces[s] - 1, 0))
            gi = seg.sec_ptr[s] + p
            A = seg.sec_xy[gi]
            B = seg.sec_xy[np.minimum(gi + 1, seg.sec_ptr[s + 1] - 1)]
            AB = B - A
            L2 = np.einsum("...i,...i->...", AB, AB)
            t = np.clip(np.einsum("...i,...i->...", q[:, None, :] - A, AB) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
            P = A + t[..., None] * AB
            dist = np.hypot(*(q[:, None, :] - P).transpose(2, 0, 1))
            better = dist < best_d
            best_d = np.where(better, dist, best_d)
            best_c = np.where(better, seg.sec_cum[gi] + t * np.sqrt(L2), best_c)
        best_d = np.where(ok & (best_d <= radius_m), best_d, np.inf)
        # one entry per (fix, section): sort by section then distance, keep the first of each run
        o = np.argsort(s * 1e7 + np.minimum(best_d, 9e6), axis=1, kind="stable")
        s = np.take_along_axis(s, o, 1)
        best_d = np.take_along_axis(best_d, o, 1)
        best_c = np.take_along_axis(best_c, o, 1)
        dup = np.zeros_like(ok)
        dup[:, 1:] = s[:, 1:] == s[:, :-1]
        best_d = np.where(dup, np.inf, best_d)
        o = np.argsort(best_d, axis=1, kind="stable")[:, :max_cand]
        s = np.take_along_axis(s, o, 1)
        dd = np.take_along_axis(best_d, o, 1)
        cc = np.take_along_axis(best_c, o, 1)
        # add the twin directions
        r = seg.sec_reverse[s]
        has = (r >= 0) & np.isfinite(dd)
        s2 = np.where(has, r, s)
        c2 = np.where(has, seg.sec_length[s2] - cc, cc)
        d2 = np.where(has, dd, np.inf)
        sec = np.concatenate([s, s2], axis=1)
        off = np.concatenate([cc, c2], axis=1)
        dist = np.concatenate([dd, d2], axis=1)
        return sec, off, dist
