"""The lane model's chain as it was computed before issue 22 made it fast: one step at a
time, every array rebuilt per step, nothing cached. Tests compare the fast path with it.
The camera modes (issue 24) are written out here the plain way too: the state's first
axis is ``(C, G)`` mode-major, the mode term and transition straight from their
definitions."""

from __future__ import annotations

import math

import numpy as np

from mapmatch.lanemodel import (
    DecodedChain,
    LaneModel,
    LaneModelParams,
    LaneObservation,
    camera_mode_log_transition,
    error_hypotheses,
    gnss_sigma_m,
    initial_log_state,
    lane_marginal,
    lane_offsets_m,
    log_transition,
    offset_grid,
    offset_log_transition,
    turn_deg,
)


def gnss_log_likelihood(widths_m, nearest_index, lateral_offset_m, accuracy_m, params):
    d = lane_offsets_m(widths_m, nearest_index, lateral_offset_m)
    z = offset_grid(params)
    road_w = max(float(np.sum(widths_m)), 1e-3)
    eps = params.gnss_outlier_share
    hyps = error_hypotheses(params)
    scale = np.array([c for c, _, _ in hyps])[:, None, None]
    share = np.array([sh for _, sh, _ in hyps])[:, None, None]
    sigma = np.maximum(
        scale * params.gnss_radius_to_sigma * float(accuracy_m), params.gnss_sigma_floor_m
    )
    s_w = sigma * np.sqrt(1.0 - share)
    r = d[None, None, :] - sigma * np.sqrt(share) * z[None, :, None]
    gauss = np.exp(-0.5 * (r / s_w) ** 2) / (math.sqrt(2.0 * math.pi) * s_w)
    return np.log((1.0 - eps) * gauss + eps / road_w + 1e-300)


def camera_log_likelihood(likelihood, n, floor):
    if likelihood is None:
        return np.zeros(n)
    c = np.asarray(likelihood, dtype=np.float64)
    if c.shape != (n,) or not np.all(np.isfinite(c)) or np.any(c < 0) or c.sum() <= 0:
        raise ValueError(f"camera likelihood must be {n} finite non-negative values")
    return np.log(floor + (1.0 - floor) * c / c.sum())


def camera_mode_log_terms(likelihood, n, params):
    """``(C, n)``: the camera term of each mode (zeros without a frame)."""
    modes = params.camera_modes
    if likelihood is None:
        return np.zeros((len(modes), n))
    f = np.exp(camera_log_likelihood(likelihood, n, params.camera_floor))
    rows = []
    for mode in modes:
        shift = {"locked": 0, "flat": None, "left": -1, "right": 1}[mode]
        row = np.full(n, f.mean())
        if shift is not None:
            for j in range(n):
                if 0 <= j + shift < n:
                    row[j] = f[j + shift]
        rows.append(row)
    return np.log(np.array(rows))


def log_emission(obs: LaneObservation, params: LaneModelParams) -> np.ndarray:
    widths = [lane.width_m for lane in obs.lanes]
    cam = camera_mode_log_terms(obs.camera_likelihood, len(widths), params)  # (C, L)
    gnss = gnss_log_likelihood(
        widths, obs.nearest_lane_index, obs.lateral_offset_m, obs.accuracy_m, params
    )  # (G, B, L)
    c, (g, b, n) = cam.shape[0], gnss.shape
    return (cam[:, None, None, :] + gnss[None]).reshape(c * g, b, n)


def transition(model: LaneModel, prev_ids, obs, dt_s, turn=0.0):
    """``(lane, offset)`` log arrays, straight from the module's functions."""
    return (
        log_transition(prev_ids, obs, dt_s, model.successors, model.params),
        offset_log_transition(dt_s, turn, model.params),
        camera_mode_log_transition(dt_s, model.params),
    )


def _mode_matrix(prob, tr):
    """The ``(S, S)`` transition of the first axis: the mode's, the receiver staying."""
    c = tr[2].shape[0]
    return np.kron(np.exp(tr[2]), np.eye(prob.shape[0] // c))


def _predict(prob, tr):
    lanes = prob @ np.exp(tr[0])
    cells = np.einsum("szj,zy->syj", lanes, np.exp(tr[1]))
    return np.einsum("st,szj->tzj", _mode_matrix(prob, tr), cells)


def _retro(prob, tr):
    prob = np.einsum("st,tzj->szj", _mode_matrix(prob, tr), prob)
    cells = np.einsum("zy,syj->szj", np.exp(tr[1]), prob)
    return cells @ np.exp(tr[0]).T


def _normalised_exp(log_p):
    m = float(np.max(log_p))
    return np.exp(log_p - m), m


def _forward(pred, log_emit):
    e, m = _normalised_exp(np.asarray(log_emit, dtype=np.float64))
    a = pred * e
    total = float(a.sum())
    if not total > 0:
        a, total = e, float(e.sum())
    return a / total, math.log(total) + m


def forward_step(prior, log_emit, tr, log_init=None):
    pred = np.exp(np.asarray(log_init, float)) if prior is None else _predict(prior, tr)
    return _forward(pred, log_emit)[0]


def viterbi(log_emit, trans, log_init):
    delta = np.asarray(log_init, float) + log_emit[0]
    back = []
    for t, tr in enumerate(trans):
        lane, offset = tr[0], tr[1]
        by_lane = delta[:, :, :, None] + lane[None, None]
        arg_i = np.argmax(by_lane, axis=2)
        best_i = np.take_along_axis(by_lane, arg_i[:, :, None, :], axis=2)[:, :, 0, :]
        by_cell = best_i[:, :, None, :] + offset[None, :, :, None]
        arg_z = np.argmax(by_cell, axis=1)
        best_z = np.take_along_axis(by_cell, arg_z[:, None], axis=1)[:, 0]
        with np.errstate(divide="ignore"):
            mode = np.log(_mode_matrix(best_z, tr))  # (S, S'), -inf across receivers
        by_hyp = best_z[:, None] + mode[:, :, None, None]  # (S, S', B', Lb)
        arg_s = np.argmax(by_hyp, axis=0)
        delta = np.take_along_axis(by_hyp, arg_s[None], axis=0)[0] + log_emit[t + 1]
        back.append((arg_i, arg_z, arg_s))
    s, z, j = np.unravel_index(int(np.argmax(delta)), delta.shape)
    best = float(delta[s, z, j])
    path = np.empty(len(log_emit), dtype=np.int64)
    path[-1] = j
    for t in range(len(back) - 1, -1, -1):
        arg_i, arg_z, arg_s = back[t]
        s = arg_s[s, z, j]
        z = arg_z[s, z, j]
        j = arg_i[s, z, j]
        path[t] = j
    return path, best


def forward_backward(log_emit, trans, log_init):
    filt = []
    log_z = 0.0
    for t in range(len(log_emit)):
        pred = np.exp(np.asarray(log_init, float)) if t == 0 else _predict(filt[-1], trans[t - 1])
        post_t, log_c = _forward(pred, log_emit[t])
        filt.append(post_t)
        log_z += log_c
    emit = [_normalised_exp(np.asarray(e, float))[0] for e in log_emit]
    post = [filt[-1]]
    beta = np.ones(log_emit[-1].shape)
    for t in range(len(trans) - 1, -1, -1):
        beta = _retro(emit[t + 1] * beta, trans[t])
        beta /= max(float(beta.max()), 1e-300)
        p = filt[t] * beta
        post.insert(0, p / p.sum())
    return post, log_z, filt


def offset_mean_m(params, joint, obs) -> float:
    z = offset_grid(params)
    scale_m = np.array(
        [
            gnss_sigma_m(obs.accuracy_m, params, c) * math.sqrt(share)
            for c, share, _ in error_hypotheses(params)
        ]
    )
    w = joint.sum(axis=2)
    scale_m = np.tile(scale_m, w.shape[0] // len(scale_m))  # the same in every camera mode
    return float(np.sum(w * scale_m[:, None] * z[None, :]))


def decode(model: LaneModel, steps) -> DecodedChain:
    params = model.params
    emit = [log_emission(o, params) for o in steps]
    trans = [
        transition(model, a.lane_ids, b, max(0.0, b.t_s - a.t_s), turn_deg(a, b))
        for a, b in zip(steps, steps[1:], strict=False)
    ]
    init = initial_log_state(params, len(steps[0].lanes))
    best, _ = viterbi(emit, trans, init)
    smoothed, log_z, filtered = forward_backward(emit, trans, init)
    lanes = tuple(lane_marginal(p) for p in smoothed)
    return DecodedChain(
        path=tuple(int(np.argmax(p)) for p in lanes),
        viterbi_path=tuple(int(x) for x in best),
        smoothed=lanes,
        filtered=tuple(lane_marginal(p) for p in filtered),
        log_evidence=log_z,
        offset_m=tuple(offset_mean_m(params, p, o) for p, o in zip(smoothed, steps, strict=True)),
    )
