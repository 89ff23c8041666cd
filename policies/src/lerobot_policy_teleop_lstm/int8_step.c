/* One select_action frame of teleop_lstm with int8 weights, in one call (see int8_kernel.py).
 *
 * Int8 layers: weights quantised per output row (symmetric, |q| <= 127, scale per row),
 * activations quantised per call per vector to int16 (symmetric, |q| <= 32767), int32 dot
 * products, y = bias + dot * w_scale[row] * x_scale. Layers with w8 == NULL keep fp32 weights,
 * stored transposed (k, n): the first layer of each encoder (its inputs mix units: metres, m/s,
 * rad/s) and the action head (int8_kernel.py).
 *
 * Built by int8_kernel.py with the host compiler at -O3 -march=native, without -ffast-math
 * (which would set flush-to-zero for the whole process when the library loads). */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

typedef struct {
    const int8_t *w8;    /* (n4, kp) int8 rows, n4 = n rounded up to 4, kp = k rounded up to 32 */
    const float *wscale; /* (n) per-row scale of w8 */
    const float *wt;     /* (k, n) fp32, transposed: used when w8 is NULL */
    const float *bias;   /* (n) */
    int32_t n, k, kp, unused;
} Linear;

typedef struct {
    const Linear *layers; /* each followed by the activation */
    const float *ln_w;    /* (out) LayerNorm after the last activation, NULL for none */
    const float *ln_b;
    float ln_eps;
    int32_t n_layers, out;
} Mlp;

typedef struct {
    Mlp vr, proprio, task, trunk, head;
    Linear out;              /* head → 28, no activation */
    const Linear *lstm_ih;   /* per layer, bias = b_ih + b_hh */
    const Linear *lstm_hh;   /* per layer, no bias */
    const float *vr_lin;     /* (28, 12) */
    const float *vr_quad;    /* (16, 10) */
    float *fa, *fb, *fcat, *fgates, *fin; /* scratch, sizes from int8_kernel.py */
    int16_t *q16; /* (max k rounded up to 32) */
    int32_t *acc;
    int32_t n_lstm, hidden, history, act, action_dim, state_dim, task_dim, vr_dim;
} Model;

enum { ACT_ELU, ACT_RELU, ACT_SILU, ACT_TANH, ACT_GELU };

static float sigmoidf(float x) { return 1.0f / (1.0f + expf(-x)); }

static void activate(float *x, int n, int act) {
    int i;
    switch (act) {
    case ACT_ELU:
        for (i = 0; i < n; i++) x[i] = x[i] > 0.0f ? x[i] : expm1f(x[i]);
        break;
    case ACT_RELU:
        for (i = 0; i < n; i++) x[i] = x[i] > 0.0f ? x[i] : 0.0f;
        break;
    case ACT_SILU:
        for (i = 0; i < n; i++) x[i] = x[i] * sigmoidf(x[i]);
        break;
    case ACT_TANH:
        for (i = 0; i < n; i++) x[i] = tanhf(x[i]);
        break;
    default:
        for (i = 0; i < n; i++) x[i] = 0.5f * x[i] * (1.0f + erff(x[i] * 0.70710678118654752f));
    }
}

static void layer_norm(float *x, int n, const float *w, const float *b, float eps) {
    double mean = 0.0, var = 0.0;
    int i;
    for (i = 0; i < n; i++) mean += x[i];
    mean /= n;
    for (i = 0; i < n; i++) var += (x[i] - mean) * (x[i] - mean);
    float inv = (float)(1.0 / sqrt(var / n + eps)), m = (float)mean;
    for (i = 0; i < n; i++) x[i] = (x[i] - m) * inv * w[i] + b[i];
}

/* acc[r] = sum_j w[r, j] * x[j] for r < n4; x and rows zero-padded to kp (a multiple of 32).
 * int8 weights sign-extended to int16 against int16 activations: each int32 lane sums kp / 8
 * products of |w| <= 127 and |x| <= 32767, so no overflow for kp <= 4096 (checked in Python). */
static void gemv_s8s16(const int8_t *w, const int16_t *x, int32_t *acc, int n4, int kp) {
#if defined(__AVX2__)
    for (int r = 0; r < n4; r += 4) {
        const int8_t *w0 = w + (long)r * kp;
        __m256i a0 = _mm256_setzero_si256(), a1 = a0, a2 = a0, a3 = a0;
        for (int j = 0; j < kp; j += 32) {
            __m256i xl = _mm256_loadu_si256((const __m256i *)(x + j));
            __m256i xh = _mm256_loadu_si256((const __m256i *)(x + j + 16));
#define ROW(i, a)                                                                             \
    {                                                                                         \
        __m256i wv = _mm256_loadu_si256((const __m256i *)(w0 + (long)(i) * kp + j));          \
        __m256i wl = _mm256_cvtepi8_epi16(_mm256_castsi256_si128(wv));                        \
        __m256i wh = _mm256_cvtepi8_epi16(_mm256_extracti128_si256(wv, 1));                   \
        a = _mm256_add_epi32(a, _mm256_madd_epi16(wl, xl));                                   \
        a = _mm256_add_epi32(a, _mm256_madd_epi16(wh, xh));                                   \
    }
            ROW(0, a0) ROW(1, a1) ROW(2, a2) ROW(3, a3)
#undef ROW
        }
        __m256i s = _mm256_hadd_epi32(_mm256_hadd_epi32(a0, a1), _mm256_hadd_epi32(a2, a3));
        __m128i t = _mm_add_epi32(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1));
        _mm_storeu_si128((__m128i *)(acc + r), t);
    }
#else
    for (int r = 0; r < n4; r++) {
        int32_t s = 0;
        for (int j = 0; j < kp; j++) s += (int32_t)w[(long)r * kp + j] * (int32_t)x[j];
        acc[r] = s;
    }
#endif
}

/* y (n) = L(x (k)); y must not alias x. */
static void linear(const Model *m, const Linear *L, const float *x, float *y) {
    int n = L->n, k = L->k, i, j;
    if (L->w8 == NULL) {
        if (L->bias) memcpy(y, L->bias, sizeof(float) * n);
        else memset(y, 0, sizeof(float) * n);
        for (j = 0; j < k; j++) {
            const float xj = x[j], *row = L->wt + (long)j * n;
            for (i = 0; i < n; i++) y[i] += xj * row[i];
        }
        return;
    }
    float amax = 0.0f;
    for (j = 0; j < k; j++) amax = fmaxf(amax, fabsf(x[j]));
    /* |sum| <= k * 127 * qmax must fit the int32 accumulator: qmax = 32767 up to k = 516,
     * less beyond (k = 576: 29356). */
    const float qmax = fminf(32767.0f, floorf(2147483647.0f / (127.0f * (float)k)));
    float sx = amax > 0.0f ? amax / qmax : 1.0f, inv = 1.0f / sx;
    for (j = 0; j < k; j++) m->q16[j] = (int16_t)lrintf(x[j] * inv);
    memset(m->q16 + k, 0, sizeof(int16_t) * (L->kp - k));
    gemv_s8s16(L->w8, m->q16, m->acc, (n + 3) & ~3, L->kp);
    for (i = 0; i < n; i++)
        y[i] = (L->bias ? L->bias[i] : 0.0f) + (float)m->acc[i] * (L->wscale[i] * sx);
}

/* out (mlp->out) = mlp(x); uses fa, fb. */
static void run_mlp(const Model *m, const Mlp *mlp, const float *x, float *out) {
    const float *src = x;
    for (int l = 0; l < mlp->n_layers; l++) {
        float *dst = l == mlp->n_layers - 1 ? out : (src == m->fa ? m->fb : m->fa);
        linear(m, &mlp->layers[l], src, dst);
        activate(dst, mlp->layers[l].n, m->act);
        src = dst;
    }
    if (mlp->n_layers == 0) memcpy(out, x, sizeof(float) * mlp->out);
    if (mlp->ln_w) layer_norm(out, mlp->out, mlp->ln_w, mlp->ln_b, mlp->ln_eps);
}

/* The 30 relative VR features of vr (14) given vr_prev (14), as vr_encoding() in Python. */
static void vr_encoding(const Model *m, const float *vr, const float *vr_prev, float *out) {
    float x[28], q[4][4];
    memcpy(x, vr, sizeof(float) * 14);
    memcpy(x + 14, vr_prev, sizeof(float) * 14);
    for (int c = 0; c < 12; c++) {
        float s = 0.0f;
        for (int r = 0; r < 28; r++) s += x[r] * m->vr_lin[r * 12 + c];
        out[c] = s;
    }
    for (int i = 0; i < 4; i++) {
        float ss = 0.0f;
        for (int j = 0; j < 4; j++) ss += x[7 * i + 3 + j] * x[7 * i + 3 + j];
        float inv = 1.0f / sqrtf(fmaxf(ss, 1e-12f));
        for (int j = 0; j < 4; j++) q[i][j] = x[7 * i + 3 + j] * inv;
    }
    for (int i = 0; i < 4; i++) {
        const float *p = q[i % 2]; /* now left, now right, now left, now right */
        float f[10] = {0};
        for (int a = 0; a < 4; a++)
            for (int b = 0; b < 4; b++) {
                float o = q[i][a] * p[b];
                for (int c = 0; c < 10; c++) f[c] += o * m->vr_quad[(4 * a + b) * 10 + c];
            }
        if (i < 2)
            for (int c = 0; c < 6; c++) out[12 + 6 * i + c] = f[c];
        else
            for (int c = 0; c < 3; c++) out[24 + 3 * (i - 2) + c] = f[6] * f[7 + c];
    }
}

/* One frame for batch rows 0..B-1. Inputs (B, ·) float32 contiguous; with has_carry == 0 the
 * carry pointers are ignored (episode start). Outputs: mean (B, action_dim) and the new carry:
 * hist (B, history-1, frame), h, c (n_lstm, B, hidden). Returns 0. */
int teleop_int8_step(const Model *m, int B, const float *vr, const float *state, const float *task,
                     int has_carry, const float *hist, const float *vr_prev, const float *h,
                     const float *c, const float *last_action, float *mean, float *hist_out,
                     float *h_out, float *c_out) {
    const int A = m->action_dim, S = m->state_dim, F = S + A, H = m->history, HD = m->hidden;
    for (int b = 0; b < B; b++) {
        float *in = m->fin; /* [vr features (32) | history (H * F)] */
        float *histv = in + 32, *frame = histv;
        memcpy(frame, state + (long)b * S, sizeof(float) * S);
        if (has_carry) memcpy(frame + S, last_action + (long)b * A, sizeof(float) * A);
        else memset(frame + S, 0, sizeof(float) * A);
        for (int t = 1; t < H; t++) { /* newest first: carry hist is oldest first */
            const float *src = has_carry ? hist + ((long)b * (H - 1) + (H - 1 - t)) * F : frame;
            memcpy(histv + (long)t * F, src, sizeof(float) * F);
        }
        for (int t = 0; t < H - 1; t++) /* new hist = ext[1:] = oldest first, frame last */
            memcpy(hist_out + ((long)b * (H - 1) + t) * F, histv + (long)(H - 2 - t) * F,
                   sizeof(float) * F);
        const float *vp = has_carry ? vr_prev + (long)b * m->vr_dim : vr + (long)b * m->vr_dim;
        vr_encoding(m, vr + (long)b * m->vr_dim, vp, in);

        float *cat = m->fcat;
        run_mlp(m, &m->vr, in, cat);
        run_mlp(m, &m->proprio, histv, cat + m->vr.out);
        run_mlp(m, &m->task, task + (long)b * m->task_dim, cat + m->vr.out + m->proprio.out);
        float *x = m->fgates + 4 * HD; /* the trunk's output, after the gates' room */
        run_mlp(m, &m->trunk, cat, x);
        for (int l = 0; l < m->n_lstm; l++) {
            const long off = ((long)l * B + b) * HD;
            float *g = m->fgates, *tmp = m->fcat; /* cat is free by now */
            linear(m, &m->lstm_ih[l], x, g);
            if (has_carry) {
                linear(m, &m->lstm_hh[l], h + off, tmp);
                for (int i = 0; i < 4 * HD; i++) g[i] += tmp[i];
            }
            float *hn = h_out + off, *cn = c_out + off;
            for (int i = 0; i < HD; i++) { /* gate order i, f, g, o */
                float cprev = has_carry ? c[off + i] : 0.0f;
                float cc = sigmoidf(g[HD + i]) * cprev + sigmoidf(g[i]) * tanhf(g[2 * HD + i]);
                cn[i] = cc;
                hn[i] = sigmoidf(g[3 * HD + i]) * tanhf(cc);
            }
            x = hn;
        }
        float *y = m->fgates; /* gates are free by now */
        run_mlp(m, &m->head, x, y);
        linear(m, &m->out, y, mean + (long)b * A);
    }
    return 0;
}

/* The context input with the tracking error (modeling_teleop_lstm.hand_error, same layout), for
 * B rows: out (B, T + 12) = [task (T) | target - palm positions (6) * inv_scale_m | per hand
 * 2 w v of q_target (x) conj(q_palm) (6) * inv_scale_rad], quaternions normalised first; vr and
 * hand (B, 14) float32. One call instead of a dozen tensor operations at batch 1. Returns 0. */
int teleop_hand_context(int B, int T, const float *task, const float *vr, const float *hand,
                        float inv_scale_m, float inv_scale_rad, float *out) {
    for (int b = 0; b < B; b++) {
        float *o = out + (long)b * (T + 12);
        memcpy(o, task + (long)b * T, sizeof(float) * T);
        for (int k = 0; k < 2; k++) {
            const float *t = vr + (long)b * 14 + 7 * k, *p = hand + (long)b * 14 + 7 * k;
            for (int i = 0; i < 3; i++) o[T + 3 * k + i] = (t[i] - p[i]) * inv_scale_m;
            float nt = t[3] * t[3] + t[4] * t[4] + t[5] * t[5] + t[6] * t[6];
            float np = p[3] * p[3] + p[4] * p[4] + p[5] * p[5] + p[6] * p[6];
            float s = 1.0f / sqrtf(fmaxf(nt, 1e-12f)) / sqrtf(fmaxf(np, 1e-12f));
            float w1 = t[3], x1 = t[4], y1 = t[5], z1 = t[6];
            float w2 = p[3], x2 = -p[4], y2 = -p[5], z2 = -p[6]; /* conj(q_palm) */
            float w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2;
            float x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2;
            float y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2;
            float z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2;
            float g = 2.0f * inv_scale_rad * w * s * s;
            o[T + 6 + 3 * k] = g * x;
            o[T + 7 + 3 * k] = g * y;
            o[T + 8 + 3 * k] = g * z;
        }
    }
    return 0;
}

/* The layout of the structs above as this compiler lays them out, for int8_kernel.py to check
 * its ctypes mirrors against when it loads the library: a row per struct (field NULL, offset 0,
 * size = sizeof) and a row per field (offsetof, sizeof), in declaration order. A field added to
 * a struct is added here too (tests/policies/test_int8_layout.py checks that each one is). */
#define LAYOUT_STRUCT(T) {#T, NULL, 0, sizeof(T)}
#define LAYOUT_FIELD(T, f) {#T, #f, offsetof(T, f), sizeof(((T *)0)->f)}
static const struct {
    const char *type, *field;
    size_t offset, size;
} LAYOUT[] = {
    LAYOUT_STRUCT(Linear),
    LAYOUT_FIELD(Linear, w8),
    LAYOUT_FIELD(Linear, wscale),
    LAYOUT_FIELD(Linear, wt),
    LAYOUT_FIELD(Linear, bias),
    LAYOUT_FIELD(Linear, n),
    LAYOUT_FIELD(Linear, k),
    LAYOUT_FIELD(Linear, kp),
    LAYOUT_FIELD(Linear, unused),
    LAYOUT_STRUCT(Mlp),
    LAYOUT_FIELD(Mlp, layers),
    LAYOUT_FIELD(Mlp, ln_w),
    LAYOUT_FIELD(Mlp, ln_b),
    LAYOUT_FIELD(Mlp, ln_eps),
    LAYOUT_FIELD(Mlp, n_layers),
    LAYOUT_FIELD(Mlp, out),
    LAYOUT_STRUCT(Model),
    LAYOUT_FIELD(Model, vr),
    LAYOUT_FIELD(Model, proprio),
    LAYOUT_FIELD(Model, task),
    LAYOUT_FIELD(Model, trunk),
    LAYOUT_FIELD(Model, head),
    LAYOUT_FIELD(Model, out),
    LAYOUT_FIELD(Model, lstm_ih),
    LAYOUT_FIELD(Model, lstm_hh),
    LAYOUT_FIELD(Model, vr_lin),
    LAYOUT_FIELD(Model, vr_quad),
    LAYOUT_FIELD(Model, fa),
    LAYOUT_FIELD(Model, fb),
    LAYOUT_FIELD(Model, fcat),
    LAYOUT_FIELD(Model, fgates),
    LAYOUT_FIELD(Model, fin),
    LAYOUT_FIELD(Model, q16),
    LAYOUT_FIELD(Model, acc),
    LAYOUT_FIELD(Model, n_lstm),
    LAYOUT_FIELD(Model, hidden),
    LAYOUT_FIELD(Model, history),
    LAYOUT_FIELD(Model, act),
    LAYOUT_FIELD(Model, action_dim),
    LAYOUT_FIELD(Model, state_dim),
    LAYOUT_FIELD(Model, task_dim),
    LAYOUT_FIELD(Model, vr_dim),
};

/* Row i of LAYOUT into the out-parameters (bytes); 0 past the last row, else 1. */
int teleop_int8_layout(int i, const char **type, const char **field, int64_t *offset,
                       int64_t *size) {
    if (i < 0 || (size_t)i >= sizeof LAYOUT / sizeof LAYOUT[0]) return 0;
    *type = LAYOUT[i].type;
    *field = LAYOUT[i].field;
    *offset = (int64_t)LAYOUT[i].offset;
    *size = (int64_t)LAYOUT[i].size;
    return 1;
}
