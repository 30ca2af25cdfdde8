/* A plain C loop of pspm's `contact` model, for `pspm bench` to compare the compiled Python
 * core against (issue 11): two 1-DOF devices (0.6 kg, friction 0.5 N s/m, saturation 8 N), the
 * coupling (2) with K1 = 100, K2 = 50 N/m, B = 5 N s/m, a 1 kHz servo with 10 physics substeps
 * (implicit midpoint: the same integrator as pspm's point mass), the operator's spring-damper
 * hand (300 N/m, 10 N s/m) on a smooth reference that presses the slave into a 20 kN/m wall,
 * 5 ms packets with uniform 0.1-0.7 s delays (reordered; stale ones dropped), and PSPM at every
 * accepted packet: the held booking, D_min (5) from the range bound, the 1-DOF projection (4),
 * the ceiling and the overflow sent with the next packet.  The servo log (t, x, v, f, tau, y,
 * ybar, E of both sides) is written to memory like the simulator's.
 *
 * It is a benchmark, not a second implementation: nothing in pspm uses it, and its numbers are
 * not compared with pspm's, only its time.
 *
 * usage: contact_loop SECONDS      prints "core_seconds <s> ticks <n> checksum <c>"
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define NSUB 10
#define PERIOD 5        /* ticks per packet */
#define QMAX 4096       /* packets in flight */

typedef struct { double t_arr, x, dE; long seq; } Packet;
typedef struct { Packet h[QMAX]; int n; } Heap;        /* min-heap on arrival time */

static void push(Heap *q, Packet p) {
    int i = q->n++;
    while (i > 0) {
        int up = (i - 1) / 2;
        if (q->h[up].t_arr <= p.t_arr) break;
        q->h[i] = q->h[up];
        i = up;
    }
    q->h[i] = p;
}

static Packet pop(Heap *q) {
    Packet top = q->h[0], last = q->h[--q->n];
    int i = 0;
    for (;;) {
        int c = 2 * i + 1;
        if (c >= q->n) break;
        if (c + 1 < q->n && q->h[c + 1].t_arr < q->h[c].t_arr) c++;
        if (last.t_arr <= q->h[c].t_arr) break;
        q->h[i] = q->h[c];
        i = c;
    }
    q->h[i] = last;
    return top;
}

static unsigned long long rng = 88172645463325252ULL;
static double uniform(void) {                            /* xorshift64 */
    rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
    return (rng >> 11) * (1.0 / 9007199254740992.0);
}

typedef struct {
    double m, b, flim, K, B, E, Ebar;
    double x, v, ybar, y, x_prev, tau_app, xmax, xmin, held, t_prev;
    double pend_in, pend_out;
    long newest;
    Heap in;
} Side;

static double ref(double t) {                            /* the hand: -50 mm -> 25 mm -> -50 mm */
    double s = 0.5 - 0.5 * cos(2.0 * M_PI * t / 25.0);
    return -0.05 + 0.075 * s + 2e-4 * sin(2.0 * M_PI * 10.0 * t);
}

/* one servo tick of a plant: NSUB implicit-midpoint substeps under the held force tau */
static void plant(Side *s, double tau, double t, double Ts, int hand, int wall) {
    double h = Ts / NSUB;
    for (int j = 0; j < NSUB; j++) {
        double tm = t + (j + 0.5) * h;
        double kx = 0.0, c = 0.0, f0 = tau;
        if (hand) { kx += 300.0; c += 10.0; f0 += 300.0 * ref(tm); }
        if (wall && s->x > 0.0) { kx += 20000.0; c += 20.0; }
        /* m (v1 - v0) / h = f0 - kx xm - (b + c) vm, xm = x0 + h vm / 2, vm = (v0 + v1) / 2 */
        double v0 = s->v, x0 = s->x;
        double a = s->m / h + 0.5 * (s->b + c) + 0.25 * kx * h;
        double v1 = (s->m / h * v0 + f0 - kx * (x0 + 0.25 * h * v0) - 0.5 * (s->b + c) * v0
                     - 0.25 * kx * h * v0) / a;
        s->x = x0 + 0.5 * h * (v0 + v1);
        s->v = v1;
    }
}

static void event(Side *s, double y, double dEy, double t) {
    double Dmin = s->t_prev < t ? s->B * (s->xmax - s->xmin) * (s->xmax - s->xmin) / (t - s->t_prev) : 0.0;
    if (s->held < Dmin) Dmin = s->held > 0.0 ? s->held : 0.0;
    double P0 = 0.5 * s->K * (s->x - s->ybar) * (s->x - s->ybar);
    double avail = s->E + dEy + Dmin;
    double P = 0.5 * s->K * (s->x - y) * (s->x - y);
    double yb = y;
    if (P - P0 > avail) {                               /* (4): the nearest y it can pay for */
        double r = sqrt(2.0 * (avail + P0) / s->K);
        yb = s->x + (y > s->x ? r : -r);
        P = avail + P0;
    }
    double E = avail - (P - P0);
    if (E > s->Ebar) { s->pend_out += E - s->Ebar; E = s->Ebar; }
    s->E = E; s->ybar = yb; s->y = y;
    s->xmax = s->xmin = s->x; s->held = 0.0; s->t_prev = t;
}

int main(int argc, char **argv) {
    double seconds = argc > 1 ? atof(argv[1]) : 140.0;
    double Ts = 1e-3;
    long n = (long)(seconds / Ts) + 1;
    double *log = malloc(sizeof(double) * n * 15);
    static Side S[2];
    for (int i = 0; i < 2; i++) {
        Side *s = &S[i];
        s->m = 0.6; s->b = 0.5; s->flim = 8.0; s->K = i ? 50.0 : 100.0; s->B = 5.0;
        s->E = 0.015; s->Ebar = 0.03;
        s->x = s->ybar = s->y = s->x_prev = s->xmax = s->xmin = -0.05;
        s->newest = -1;
    }
    long seq = 0;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long it = 0; it < n; it++) {
        double t = it * Ts;
        for (int i = 0; i < 2; i++) {
            Side *s = &S[i];
            double dx = s->x - s->x_prev;            /* the held booking of the last tick */
            s->held += -(s->tau_app + s->K * (s->x_prev - s->ybar)) * dx - 0.5 * s->K * dx * dx;
            s->x_prev = s->x;
            if (s->x > s->xmax) s->xmax = s->x;
            if (s->x < s->xmin) s->xmin = s->x;
            int got = 0;
            double y = s->y;
            while (s->in.n && s->in.h[0].t_arr <= t) {
                Packet p = pop(&s->in);
                s->pend_in += p.dE;
                if (p.seq > s->newest) { s->newest = p.seq; y = p.x; got = 1; }
            }
            if (got) { event(s, y, s->pend_in, t); s->pend_in = 0.0; }
        }
        if (it % PERIOD == 0) {
            for (int i = 0; i < 2; i++) {
                Packet p = {t + 0.1 + 0.6 * uniform(), S[i].x, S[i].pend_out, seq};
                if (S[1 - i].in.n < QMAX) push(&S[1 - i].in, p);
                S[i].pend_out = 0.0;
            }
            seq++;
        }
        double *r = log + it * 15;
        r[0] = t;
        for (int i = 0; i < 2; i++) {
            Side *s = &S[i];
            double tau = -s->B * s->v - s->K * (s->x - s->ybar);
            double app = tau > s->flim ? s->flim : (tau < -s->flim ? -s->flim : tau);
            s->tau_app = app;
            r[1 + 7 * i] = s->x; r[2 + 7 * i] = s->v; r[3 + 7 * i] = app; r[4 + 7 * i] = tau;
            r[5 + 7 * i] = s->y; r[6 + 7 * i] = s->ybar; r[7 + 7 * i] = s->E;
            plant(s, app, t, Ts, i == 0, i == 1);
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double sum = 0.0;
    for (long k = 0; k < n * 15; k += 97) sum += log[k];
    printf("core_seconds %.9f ticks %ld checksum %.6g\n",
           (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec), n, sum);
    free(log);
    return 0;
}
