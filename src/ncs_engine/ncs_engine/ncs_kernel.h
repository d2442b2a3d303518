/* The engine's C kernel: what both of its paths share.
 *
 * The kernel's inputs (NcsInputs, mirrored field for field by ncs_engine.kernel.KernelInputs, a
 * ctypes.Structure), its outputs (NcsOutputs), and the rules both paths use as they are: the
 * random stream (ncs_netem/rng.py: SplitMix64 seeding, xoshiro256+) and the drawing of a path's
 * packet fates (ncs_netem/channel.py: packet_arrivals). The general path (general.c) runs any
 * batch the engine accepts, one lane at a time; the lock-step path (lockstep.c, AVX2 only) runs
 * the paper's common case four lanes per vector. Built with -ffp-contract=off and no fast-math,
 * so every floating-point operation rounds as written. tests/test_kernel.py ties each rule written
 * here to its one Python definition.
 */
#ifndef NCS_KERNEL_H
#define NCS_KERNEL_H

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef uint64_t u64;
typedef int64_t i64;

#define KEY_BITS 20                      /* arrival times in 2**-20 plant ticks (channel.py) */
#define KEY_ONE (INT64_C(1) << KEY_BITS)
#define BIG (INT64_C(1) << 62)           /* "never": past any horizon */
#define SAFE (1.0 + 1e-9)                /* closed-form ITAE margin (general.c) */
#define N_METRICS 11 /* J, ITAE, ISCO, IAE, ISE, ITSE, ISTES, t_diverged, overshoot, settling_time, peak_u */
#define N_COUNTS 5                       /* sent, dropped, discarded, delivered, in_flight */

/* One network path (ncs_netem.channel.PathArrays). */
typedef struct {
    i64 drop_threshold;    /* lost iff the draw's high 32 bits are below this */
    i64 stream;            /* random stream id of the path */
    i64 exclusive;         /* 1: arrival at floor(key) + 1; 0: at ceil(key) */
    i64 tso;               /* 1: time-stamp ordered buffer at the receiver */
    i64 n_quantile_steps;  /* quantile table length - 1 */
    i64 n_trace;           /* replayed delays (0: none) */
    const double *quantile_table;
    const double *trace;
} NcsPath;

/* Everything one batch needs (ncs_plant.PeriodResponse's arrays under plain names). */
typedef struct {
    /* time grid */
    i64 ticks_per_period;               /* m */
    i64 n_periods;                      /* K */
    double tick;                        /* h, s */
    double period;                      /* Ts, s */
    /* plant */
    i64 n_states;
    i64 input_delay_ticks;              /* whole ticks of transport delay */
    i64 modal_plant;                    /* 1: the period transition is diagonal */
    double feedthrough;                 /* D */
    const double *output_weights;       /* C, n_states */
    const double *period_transition;    /* Pm = Phi^m, n_states x n_states */
    const double *tick_output_of_state; /* CP, m x n_states */
    const double *tick_output_of_held;  /* CYab, m */
    const double *tick_output_of_step;  /* CYoff, (m + 1) x m */
    const double *end_state_of_held;    /* Sab_m, n_states */
    const double *end_state_of_step;    /* Send, (m + 1) x n_states */
    const double *tick_sum_of_state;    /* W0P, n_states */
    const double *tick_moment_of_state; /* W1P, n_states */
    double tick_sum_of_held;            /* W0ab */
    double tick_moment_of_held;         /* W1ab */
    const double *tick_sum_of_step;     /* W0off, m + 1 */
    const double *tick_moment_of_step;  /* W1off, m + 1 */
    const double *motion_of_state;      /* MP, n_states */
    double motion_of_held;              /* Mres */
    const double *motion_of_step;       /* Moff, m + 1 */
    const double *equilibrium;          /* Xeq, n_states */
    /* controllers (a lane's is controller_of_lane[lane]) */
    i64 n_controllers;
    i64 controller_states;              /* nc: every controller padded to this */
    const double *controller_A;         /* n_controllers x nc x nc */
    const double *controller_B;         /* n_controllers x nc */
    const double *controller_C;         /* n_controllers x nc */
    const double *controller_D;         /* n_controllers */
    const i64 *controller_modal;        /* 1: lower bidiagonal A */
    const double *lockstep_rows;        /* lock-step path: n_controllers x 50 (lockstep.c) */
    i64 lockstep_kind;                  /* lock-step path: the lanes' controller kind */
    /* network */
    NcsPath sensor_path;                /* sensor -> controller */
    NcsPath actuator_path;              /* controller -> actuator */
    /* loop and cost */
    double setpoint;
    double disturbance_size;
    i64 disturbance_tick;               /* -1: none */
    double w_itae, w_isco;
    double divergence_bound;            /* R1: |y_k| above it (or y_k not finite) -> diverged at k Ts */
    double control_bound;               /* R1: |u_k| above it (or u_k not finite) -> diverged at k Ts */
    double umax;                        /* actuator limit: u = sat(v) to [-umax, umax] (+inf: none; general path) */
    i64 anti_windup;                    /* 1: clamp (hold the controller state while saturated and driven further) */
    double settling_band;               /* settling band, a fraction of |r| (response metrics) */
    double penalty;
    i64 isco_of_applied;                /* ISCO of the applied signal, not of the commands */
    i64 all_metrics;                    /* IAE, ISE, ITSE, ISTES and the response metrics too */
    i64 record;                         /* traces y, u, u_applied */
} NcsInputs;

typedef struct {
    double *metrics;      /* lanes x N_METRICS */
    i64 *counts;          /* lanes x 2 x N_COUNTS */
    double *y;            /* lanes x (K + 1), when recorded */
    double *u;            /* lanes x K */
    double *u_applied;    /* lanes x K */
} NcsOutputs;

/* ------------------------------------------------------------- random streams (rng.py) */
static inline u64 splitmix64(u64 z)
{
    z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
    return z ^ (z >> 31);
}

static inline void seed_state(i64 seed, i64 stream, u64 s[4])
{
    u64 x = (u64)seed ^ ((u64)stream * UINT64_C(0xD1B54A32D192ED03));
    for (int i = 0; i < 4; i++) {
        x = x + UINT64_C(0x9E3779B97F4A7C15);
        s[i] = splitmix64(x);
    }
    if (s[0] == 0 && s[1] == 0 && s[2] == 0 && s[3] == 0)
        s[0] = 1;
}

static inline u64 next_u64(u64 s[4])
{
    const u64 r = s[0] + s[3], t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = (s[3] << 45) | (s[3] >> 19);
    return r;
}

/* ------------------------------------------------------- packet fates (channel.py) */
/* packet_arrivals: keys[k * stride] = arrival time of packet k in 2**-20 ticks, or lost_key.
 * One loop per delay law (trace, two-point table, longer table), the state in locals, so that the
 * xoshiro256+ chain stays in registers; every packet's operations are those of channel.py. */
#define DRAW_LOOP(DELAY)                                                                   \
    for (i64 k = 0; k < n; k++) {                                                          \
        const u64 z = s0 + s3, t = s1 << 17;                                               \
        s2 ^= s0;                                                                          \
        s3 ^= s1;                                                                          \
        s1 ^= s2;                                                                          \
        s0 ^= s3;                                                                          \
        s2 ^= t;                                                                           \
        s3 = (s3 << 45) | (s3 >> 19);                                                      \
        int lost = (z >> 32) < thr;                                                        \
        double d;                                                                          \
        DELAY                                                                              \
        const i64 key = k * step + (i64)(d * scale + 0.5);                                 \
        keys[k * stride] = lost ? lost_key : key;                                          \
    }

static inline void draw_keys(i64 seed, const NcsPath *p, i64 n, i64 m, double h, i64 *keys, i64 stride,
                             i64 lost_key)
{
    u64 st[4];
    seed_state(seed, p->stream, st);
    const u64 first = next_u64(st);
    u64 s0 = st[0], s1 = st[1], s2 = st[2], s3 = st[3];
    const i64 n_tr = p->n_trace, n_q = p->n_quantile_steps;
    const i64 offset = n_tr > 0 ? (i64)(first % (u64)n_tr) : 0;
    const double *qt = p->quantile_table, *trace = p->trace;
    const double q0 = qt[0], span = qt[1] - qt[0];
    const u64 thr = (u64)p->drop_threshold;
    const double inv32 = 1.0 / 4294967296.0, scale = (double)KEY_ONE / h;
    const i64 step = m * KEY_ONE;
    if (n_tr > 0) {
        DRAW_LOOP(d = trace[(offset + k) % n_tr]; lost = lost || d < 0.0;)
    } else if (n_q == 1) {
        DRAW_LOOP(d = q0 + ((double)(i64)(z & UINT64_C(0xFFFFFFFF)) * inv32) * span;)
    } else {
        DRAW_LOOP(const double pos = ((double)(i64)(z & UINT64_C(0xFFFFFFFF)) * inv32) * (double)n_q;
                  const i64 i = (i64)pos;
                  d = qt[i] + (pos - (double)i) * (qt[i + 1] - qt[i]);)
    }
}
#undef DRAW_LOOP

#endif
