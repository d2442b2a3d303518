"""The compiled episode kernel: lanes in lock-step groups, groups in parallel (numba prange).

It composes the objects of the model packages: the plant's :class:`~ncs_plant.DiscretePlant`
matrices, each lane's :class:`~ncs_controller.DiscreteController` matrices, and the channel
schedule functions of :mod:`ncs_netem.channel` (called, not re-implemented). Per lane the
network's timing is drawn first (it does not depend on signal values); then a group of ``GROUP``
lanes is stepped together, sampling period by sampling period and, inside, tick by tick, with
the lane index innermost so that the lanes' independent recurrences overlap in the CPU.

Lanes never mix: lane ``i``'s arithmetic is the same whatever group or thread it runs in, so a
seed gives the same trajectory bit for bit whatever the batch.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from ncs_netem.channel import packet_arrivals, receiver_events

BIG = np.int64(1) << np.int64(62)
N_METRICS = 8
GROUP = 8


@njit(cache=True)
def _run_group(grp, seeds,
              Phi, Ga, Gb, Cp, Dp, d, has_f, p_modal,
              Ad, Bd, Cd, Dd, c_modal,
              m, K, h, Ts,
              sc_thr, sc_q, sc_tr, sc_tso, sc_stream, sc_ex,
              ca_thr, ca_q, ca_tr, ca_tso, ca_stream, ca_ex,
              r, dist_size, dist_tick,
              w1, w2, isco_applied, y_bound, penalty, full,
              metrics, counts, rec, rec_y, rec_u, rec_ua):
    n_lanes = seeds.shape[0]
    nx = Phi.shape[0]
    nc = Ad.shape[1]
    n_ticks = K * m
    T = K * Ts
    G = GROUP
    l0 = grp * G
    gl = min(G, n_lanes - l0)
    # ---- network schedules (value independent) ----
    keys = np.empty(K, np.int64)
    order = np.empty(K, np.int64)
    cnt = np.zeros(5, np.int64)
    # lane index last everywhere: the lanes of one instant share cache lines
    sc_t = np.empty((K + 1, G), np.int64)
    sc_qi = np.empty((K + 1, G), np.int64)
    ca_t = np.empty((K + 1, G), np.int64)
    ca_qi = np.empty((K + 1, G), np.int64)
    n_ca = np.zeros(G, np.int64)
    for a in range(G):
        if a >= gl:
            sc_t[0, a] = BIG
            ca_t[0, a] = BIG
            continue
        lane = l0 + a
        packet_arrivals(seeds[lane], sc_stream, K, m, h, sc_thr, sc_q, sc_tr, keys)
        receiver_events(keys, K, n_ticks, sc_tso, sc_ex, sc_t[:, a], sc_qi[:, a], cnt, order)
        for i in range(5):
            counts[lane, 0, i] = cnt[i]
        packet_arrivals(seeds[lane], ca_stream, K, m, h, ca_thr, ca_q, ca_tr, keys)
        n_ca[a] = receiver_events(keys, K, n_ticks, ca_tso, ca_ex, ca_t[:, a], ca_qi[:, a], cnt, order)
        for i in range(5):
            counts[lane, 1, i] = cnt[i]

    # ---- loop state, lane index last ----
    x = np.zeros((nx, G))
    xn = np.zeros((nx, G))
    xc = np.zeros((nc, G))
    xcn = np.zeros(nc)
    ys = np.zeros((K + 1, G))
    uc = np.zeros((K, G))
    vt = np.zeros((m, G))
    v_prev = np.zeros(G)
    ua_eff = np.zeros(G)
    p_sc = np.zeros(G, np.int64)
    p_ca = np.zeros(G, np.int64)
    held = np.full(G, -1, np.int64)
    alive = np.ones(G, np.bool_)
    t_div = np.full(G, -1.0)
    s_itae = np.zeros(G)
    s_iae = np.zeros(G)
    s_ise = np.zeros(G)
    s_itse = np.zeros(G)
    s_istes = np.zeros(G)
    s_isco = np.zeros(G)
    for k in range(K):
        j0 = k * m
        for a in range(gl):
            # 1. sensor sample (with D: the input held just before this instant)
            y = Dp * v_prev[a]
            for i in range(nx):
                y += Cp[i] * x[i, a]
            if alive[a] and (abs(y) > y_bound or not np.isfinite(y)):
                alive[a] = False
                t_div[a] = k * Ts
                for i in range(nx):
                    x[i, a] = 0.0
                for i in range(nc):
                    xc[i, a] = 0.0
                v_prev[a] = 0.0
                ua_eff[a] = 0.0
            ys[k, a] = y
            # 2. controller on the newest held measurement
            lane = l0 + a
            while sc_t[p_sc[a], a] <= j0:
                held[a] = sc_qi[p_sc[a], a]
                p_sc[a] += 1
            u = 0.0
            if alive[a]:
                e = r - (ys[held[a], a] if held[a] >= 0 else 0.0)
                u = Dd[lane] * e
                for i in range(nc):
                    u += Cd[lane, i] * xc[i, a]
                if c_modal[lane]:  # lower bidiagonal: update from the last state down
                    for i in range(nc - 1, 0, -1):
                        xc[i, a] = Ad[lane, i, i] * xc[i, a] + Ad[lane, i, i - 1] * xc[i - 1, a] + Bd[lane, i] * e
                    if nc > 0:
                        xc[0, a] = Ad[lane, 0, 0] * xc[0, a] + Bd[lane, 0] * e
                else:
                    for i in range(nc):
                        acc = 0.0
                        for q in range(nc):
                            acc += Ad[lane, i, q] * xc[q, a]
                        xcn[i] = acc + Bd[lane, i] * e
                    for i in range(nc):
                        xc[i, a] = xcn[i]
            uc[k, a] = u
            s_isco[a] += u * u
            # 3. actuator: the plant input of every tick of this period (held value, then the
            #    changes that land inside the period; all shifted by the transport delay d)
            cur = ua_eff[a] if alive[a] else 0.0
            for i in range(m):
                vt[i, a] = cur
            while ca_t[p_ca[a], a] + d < j0 + m:
                off = ca_t[p_ca[a], a] + d - j0
                ua_eff[a] = uc[ca_qi[p_ca[a], a], a]
                p_ca[a] += 1
                cur = ua_eff[a] if alive[a] else 0.0
                for i in range(off, m):
                    vt[i, a] = cur
            if dist_tick >= 0 and alive[a] and dist_tick + d < j0 + m:
                for i in range(max(0, dist_tick + d - j0), m):
                    vt[i, a] += dist_size
        # 4. plant ticks, lanes innermost
        for i in range(m):
            tt = (j0 + i) * h
            if nx == 1 and p_modal and not has_f and Dp == 0.0 and not full:
                phi = Phi[0, 0]
                gb = Gb[0]
                c0 = Cp[0]
                for a in range(G):
                    ae = abs(r - c0 * x[0, a])
                    s_itae[a] += tt * ae
                    x[0, a] = phi * x[0, a] + gb * vt[i, a]
                continue
            for a in range(G):
                vc = vt[i, a]
                vp = v_prev[a]
                y = Dp * (vp if has_f else vc)
                for q in range(nx):
                    y += Cp[q] * x[q, a]
                ee = r - y
                ae = abs(ee)
                s_itae[a] += tt * ae
                if full:
                    e2 = ee * ee
                    s_iae[a] += ae
                    s_ise[a] += e2
                    s_itse[a] += tt * e2
                    s_istes[a] += tt * tt * e2
            if p_modal:
                for q in range(nx):
                    phi = Phi[q, q]
                    ga = Ga[q]
                    gb = Gb[q]
                    if has_f:
                        for a in range(G):
                            x[q, a] = phi * x[q, a] + ga * v_prev[a] + gb * vt[i, a]
                    else:
                        for a in range(G):
                            x[q, a] = phi * x[q, a] + gb * vt[i, a]
            else:
                for a in range(G):
                    for q in range(nx):
                        acc = 0.0
                        for q2 in range(nx):
                            acc += Phi[q, q2] * x[q2, a]
                        xn[q, a] = acc + Ga[q] * v_prev[a] + Gb[q] * vt[i, a]
                for q in range(nx):
                    for a in range(G):
                        x[q, a] = xn[q, a]
            for a in range(G):
                v_prev[a] = vt[i, a]

    # ---- close the integrals, score, record ----
    TN = n_ticks * h
    for a in range(gl):
        lane = l0 + a
        if alive[a]:
            y = Dp * v_prev[a]
            for i in range(nx):
                y += Cp[i] * x[i, a]
            ys[K, a] = y
            eN = r - y
            e0 = r - ys[0, a]
            itae = h * (s_itae[a] + 0.5 * TN * abs(eN))
            if isco_applied:
                isco = 0.0
                for i in range(n_ca[a]):
                    t1 = ca_t[i + 1, a] if i + 1 < n_ca[a] else n_ticks
                    uq = uc[ca_qi[i, a], a]
                    isco += uq * uq * (t1 - ca_t[i, a])
                isco *= h
            else:
                isco = s_isco[a] * Ts
            metrics[lane, 0] = w1 * itae + w2 * isco
            metrics[lane, 1] = itae
            metrics[lane, 2] = isco
            if full:
                metrics[lane, 3] = h * (s_iae[a] + 0.5 * (abs(eN) - abs(e0)))
                metrics[lane, 4] = h * (s_ise[a] + 0.5 * (eN * eN - e0 * e0))
                metrics[lane, 5] = h * (s_itse[a] + 0.5 * TN * eN * eN)
                metrics[lane, 6] = h * (s_istes[a] + 0.5 * TN * TN * eN * eN)
            else:
                for i in range(3, 7):
                    metrics[lane, i] = np.nan
            metrics[lane, 7] = -1.0
        else:
            metrics[lane, 0] = penalty * (2.0 - t_div[a] / T)
            for i in range(1, 7):
                metrics[lane, i] = np.nan
            metrics[lane, 7] = t_div[a]
        if rec:
            k_end = K if alive[a] else int(round(t_div[a] / Ts))
            p = 0
            uav = 0.0
            for k in range(K):
                while ca_t[p, a] <= k * m:
                    uav = uc[ca_qi[p, a], a]
                    p += 1
                ok = k < k_end
                rec_y[lane, k] = ys[k, a] if ok else np.nan
                rec_u[lane, k] = uc[k, a] if ok else np.nan
                rec_ua[lane, k] = uav if ok else np.nan
            rec_y[lane, K] = ys[K, a] if alive[a] else np.nan


@njit(cache=True, parallel=True)
def run_lanes(seeds,
              Phi, Ga, Gb, Cp, Dp, d, has_f, p_modal,
              Ad, Bd, Cd, Dd, c_modal,
              m, K, h, Ts,
              sc_thr, sc_q, sc_tr, sc_tso, sc_stream, sc_ex,
              ca_thr, ca_q, ca_tr, ca_tso, ca_stream, ca_ex,
              r, dist_size, dist_tick,
              w1, w2, isco_applied, y_bound, penalty, full,
              metrics, counts, rec, rec_y, rec_u, rec_ua):
    """Run every lane; see the module docstring. Outputs are written in place."""
    n_groups = (seeds.shape[0] + GROUP - 1) // GROUP
    for grp in prange(n_groups):
        _run_group(grp, seeds, Phi, Ga, Gb, Cp, Dp, d, has_f, p_modal, Ad, Bd, Cd, Dd, c_modal, m, K, h, Ts, sc_thr, sc_q, sc_tr, sc_tso, sc_stream, sc_ex, ca_thr, ca_q, ca_tr, ca_tso, ca_stream, ca_ex, r, dist_size, dist_tick, w1, w2, isco_applied, y_bound, penalty, full, metrics, counts, rec, rec_y, rec_u, rec_ua)
