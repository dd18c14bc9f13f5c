"""The fleet matcher's per-bus state, declared: a struct of arrays over bus slots.

Row ``s`` of every array belongs to the bus in slot ``s`` (``FleetMatcher._slots``). Arrays, not
one object per bus, so that a step for all buses that sent a fix is a handful of fancy-indexed
numpy operations. Shapes below: B = capacity (bus slots), C = candidate columns per fix
(2 × ``max_cand``: each road line in both directions), H = ring length (``lag`` + 1 HMM steps),
W = standstill window (``stand_window`` fixes, at least 1).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass
class MatcherState:
    # run bookkeeping
    nstep: np.ndarray     # (B,) int64    HMM steps of the current run (ring position = nstep % H)
    ndec: np.ndarray      # (B,) int64    decisions emitted in the current run
    new_run: np.ndarray   # (B,) bool     the next decision is the first of a run
    n_out: np.ndarray     # (B,) int64    outliers in a row
    route: np.ndarray     # (B,) int64    row of the bus's route mask, -1 = no route
    # Viterbi: score of each candidate column of the newest step (normalised, max 0; -inf = dead)
    score: np.ndarray     # (B, C) float64
    # ring of the last H steps: the candidates, back-pointers and fix of each step
    r_sec: np.ndarray     # (B, H, C) int64    candidate section
    r_off: np.ndarray     # (B, H, C) float64  candidate chainage on it (m)
    r_dist: np.ndarray    # (B, H, C) float64  fix-to-candidate distance (m), inf = no candidate
    r_bp: np.ndarray      # (B, H, C) int64    back-pointer: best column of the previous step, -1 at a run start
    r_t: np.ndarray       # (B, H) float64     fix time (s)
    r_xy: np.ndarray      # (B, H, 2) float64  fix position (metric; a standstill placed by its mean: that mean)
    r_held: np.ndarray    # (B, H) bool        the step absorbed a standstill
    r_t2: np.ndarray      # (B, H) float64     time of the last fix the step absorbed (= r_t if none)
    r_nh: np.ndarray      # (B, H) int64       fixes the step absorbed in a standstill
    r_sxy: np.ndarray     # (B, H, 2) float64  sum of the step's fix positions (its own + the absorbed ones)
    r_sig: np.ndarray     # (B, H) float64     σ (m) of the step's own fix
    r_w: np.ndarray       # (B, H) float64     how many fixes the distance term in the step's scores counts (1; a standstill's mean: up to hold_average_fixes)
    r_early: np.ndarray   # (B, H) bool        the step was decided early, while the bus stood (hold_decide_s)
    r_j: np.ndarray       # (B, H) int64       … the candidate column it was decided on
    r_fork: np.ndarray    # (B, H) bool        the held step was tried for a decision up to the junction before it (`_decide_fork`)
    tail_p: np.ndarray    # (B,) int64         ring position of an early-decided standstill whose last fix is still to be handed on, -1 none
    # the previous accepted fix
    has_last: np.ndarray  # (B,) bool
    last_t: np.ndarray    # (B,) float64 s, -inf = none
    last_xy: np.ndarray   # (B, 2) float64
    # standstill/heading window: ring of the last W fix positions
    w_xy: np.ndarray      # (B, W, 2) float64
    w_n: np.ndarray       # (B,) int64  fixes written to the window in this run

    @classmethod
    def empty(cls, cap: int, n_cand: int, ring: int, window: int) -> MatcherState:
        """State for ``cap`` buses, each row as a bus that has sent nothing yet."""
        B, C, H, W = cap, n_cand, ring, max(1, window)
        return cls(
            nstep=np.zeros(B, np.int64), ndec=np.zeros(B, np.int64), new_run=np.ones(B, bool),
            n_out=np.zeros(B, np.int64), route=np.full(B, -1, np.int64),
            score=np.full((B, C), -np.inf),
            r_sec=np.zeros((B, H, C), np.int64), r_off=np.zeros((B, H, C)), r_dist=np.full((B, H, C), np.inf),
            r_bp=np.zeros((B, H, C), np.int64), r_t=np.zeros((B, H)), r_xy=np.zeros((B, H, 2)),
            r_held=np.zeros((B, H), bool), r_t2=np.zeros((B, H)), r_nh=np.zeros((B, H), np.int64),
            r_sxy=np.zeros((B, H, 2)), r_sig=np.ones((B, H)), r_w=np.ones((B, H)),
            r_early=np.zeros((B, H), bool), r_j=np.zeros((B, H), np.int64),
            r_fork=np.zeros((B, H), bool), tail_p=np.full(B, -1, np.int64),
            has_last=np.zeros(B, bool), last_t=np.full(B, -np.inf), last_xy=np.zeros((B, 2)),
            w_xy=np.zeros((B, W, 2)), w_n=np.zeros(B, np.int64),
        )

    @property
    def capacity(self) -> int:
        return len(self.nstep)

    def grown(self, cap: int) -> MatcherState:
        """A copy with room for ``cap`` buses: the existing rows kept, the new ones empty."""
        C, H, W = self.score.shape[1], self.r_sec.shape[1], self.w_xy.shape[1]
        new = MatcherState.empty(cap, C, H, W)
        n = self.capacity
        for f in fields(self):
            getattr(new, f.name)[:n] = getattr(self, f.name)
        return new

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f.name).nbytes for f in fields(self))
