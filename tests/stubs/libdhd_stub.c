/* A stand-in for the Force Dimension SDK's libdrd.so (which holds the dhd API), for tests only
 * (tests/test_forcedimension.py builds it with `gcc -shared -fPIC`).  It never touches hardware.
 *
 * forcedimension-core binds ~220 dhd/drd functions at import; the test build adds a generated
 * file that defines every one of them not defined here as a call that fails (-1, error
 * NOT_IMPLEMENTED) and counts itself in stub_unimplemented(): a driver that calls one is caught.
 * Defined here: what the pspm adapter calls (dhdGetSDKVersion, dhdGetDeviceCount, dhdOpen,
 * dhdOpenID, dhdClose, dhdGetSystemName, dhdEnableForce, dhdSetMaxForce, dhdGetMaxForce,
 * dhdSetWatchdog, dhdGetPosition, dhdGetLinearVelocity, dhdSetForce, dhdErrorGetLast,
 * dhdErrorGetLastStr, dhdErrorGetStr) and stub_* controls and getters for the tests.
 *
 * The device: a fixed 3-axis point [m] and velocity [m/s] set by stub_set_state, or none at all
 * (stub_set_devices(0): dhdOpen fails with NO_DEVICE_FOUND).  Reads fail with COM after
 * stub_fail_reads_after(n) successful ones; dhdSetForce refuses (-1, INVALID) a force above
 * stub_set_refuse_above(F) [N] and saturates at the max force set (returns MOTOR_SATURATED, 2).
 * stub_misuse() counts calls made in the wrong state (a force set while closed or forces
 * disabled, a second open): a correct client leaves it at 0. */
#include <math.h>
#include <pthread.h>
#include <string.h>

#define NO_ERROR 0
#define COM 2
#define NO_DEVICE_FOUND 5
#define NOT_IMPLEMENTED 10
#define INVALID 21
#define MOTOR_SATURATED 2

static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
static int devices = 1, opened, force_on, err, misuse, watchdog = -1, reads_left = -1, closes;
static double pos[3], vel[3], last_force[3], max_force = -1.0, refuse_above = INFINITY;
static long reads, forces_set, saturated_sets, refused_sets;
long unimplemented;

static const char *err_str(int e) {
    switch (e) {
    case NO_ERROR: return "no error";
    case COM: return "communication error between the host and the HapticDevice";
    case NO_DEVICE_FOUND: return "no compatible Force Dimension device found";
    case NOT_IMPLEMENTED: return "feature not implemented (stub)";
    case INVALID: return "invalid argument";
    default: return "undocumented error";
    }
}

/* ---- the dhd calls the adapter makes ---------------------------------------------------- */
void dhdGetSDKVersion(int *major, int *minor, int *release, int *revision) {
    *major = 3; *minor = 16; *release = 0; *revision = 0;
}
int dhdErrorGetLast(void) { return err; }
const char *dhdErrorGetLastStr(void) { return err_str(err); }
const char *dhdErrorGetStr(int e) { return err_str(e); }
int dhdGetDeviceCount(void) { return devices; }

int dhdOpen(void) {
    pthread_mutex_lock(&mu);
    int r = 0;
    if (devices <= 0) { err = NO_DEVICE_FOUND; r = -1; }
    else { if (opened) misuse++; opened = 1; err = NO_ERROR; }
    pthread_mutex_unlock(&mu);
    return r;
}
int dhdOpenID(char id) {
    if (id < 0 || id >= devices) { err = NO_DEVICE_FOUND; return -1; }
    int r = dhdOpen();
    return r < 0 ? r : id;
}
int dhdClose(char id) {
    (void)id;
    pthread_mutex_lock(&mu);
    if (!opened) misuse++;
    opened = 0; force_on = 0; closes++;
    pthread_mutex_unlock(&mu);
    return 0;
}
const char *dhdGetSystemName(char id) { (void)id; return opened ? "stub.3" : 0; }
int dhdEnableForce(char on, char id) {
    (void)id;
    if (!opened) { misuse++; err = INVALID; return -1; }
    force_on = on != 0;
    return 0;
}
int dhdSetMaxForce(double limit, char id) { (void)id; max_force = limit; return 0; }
double dhdGetMaxForce(char id) { (void)id; return max_force; }
int dhdSetWatchdog(unsigned char duration, char id) { (void)id; watchdog = duration; return 0; }

static int read_ok(void) {
    if (!opened) { misuse++; err = INVALID; return 0; }
    if (reads_left == 0) { err = COM; return 0; }
    if (reads_left > 0) reads_left--;
    reads++;
    return 1;
}
int dhdGetPosition(double *px, double *py, double *pz, char id) {
    (void)id;
    pthread_mutex_lock(&mu);
    int ok = read_ok();
    if (ok) { *px = pos[0]; *py = pos[1]; *pz = pos[2]; }
    pthread_mutex_unlock(&mu);
    return ok ? 0 : -1;
}
int dhdGetLinearVelocity(double *vx, double *vy, double *vz, char id) {
    (void)id;
    pthread_mutex_lock(&mu);
    int ok = read_ok();
    if (ok) { *vx = vel[0]; *vy = vel[1]; *vz = vel[2]; }
    pthread_mutex_unlock(&mu);
    return ok ? 0 : -1;
}
int dhdSetForce(double fx, double fy, double fz, char id) {
    (void)id;
    pthread_mutex_lock(&mu);
    int r = 0;
    double n = sqrt(fx * fx + fy * fy + fz * fz);
    if (!opened) { misuse++; err = INVALID; r = -1; }
    else if (!(n <= refuse_above)) { err = INVALID; refused_sets++; r = -1; }
    else {
        if (!force_on && n > 0) misuse++;
        double s = (max_force >= 0 && n > max_force) ? max_force / n : 1.0;
        last_force[0] = force_on ? fx * s : 0; last_force[1] = force_on ? fy * s : 0;
        last_force[2] = force_on ? fz * s : 0;
        forces_set++;
        if (s < 1.0) { saturated_sets++; r = MOTOR_SATURATED; }
    }
    pthread_mutex_unlock(&mu);
    return r;
}

/* ---- controls and getters for the tests ------------------------------------------------- */
int stub_is_dhd_stub(void) { return 1; }
void stub_set_devices(int n) { devices = n; }
void stub_set_state(const double *p, const double *v) {
    pthread_mutex_lock(&mu);
    memcpy(pos, p, sizeof pos); memcpy(vel, v, sizeof vel);
    pthread_mutex_unlock(&mu);
}
void stub_fail_reads_after(int n) { reads_left = n; }
void stub_set_refuse_above(double f) { refuse_above = f; }
void stub_get_force(double *f) {
    pthread_mutex_lock(&mu);
    memcpy(f, last_force, sizeof last_force);
    pthread_mutex_unlock(&mu);
}
int stub_opened(void) { return opened; }
int stub_force_on(void) { return force_on; }
int stub_watchdog(void) { return watchdog; }
int stub_misuse(void) { return misuse; }
int stub_closes(void) { return closes; }
long stub_reads(void) { return reads; }
long stub_forces_set(void) { return forces_set; }
long stub_refused_sets(void) { return refused_sets; }
long stub_unimplemented(void) { return unimplemented; }
double stub_max_force(void) { return max_force; }
void stub_set_error(int e) { err = e; }
