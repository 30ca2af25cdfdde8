/* A stand-in for OpenHaptics' libHD.so, for tests only (tests/test_openhaptics.py builds it with
 * `gcc -shared -fPIC -pthread -Wl,-soname,libHD.so`).  It never touches hardware.
 *
 * It exports the HD calls pyOpenHaptics 1.0.x makes through ctypes (hdInitDevice, hdGetString,
 * hdEnable, hdStartScheduler, hdScheduleAsynchronous/Synchronous, hdGetCurrentDevice,
 * hdBeginFrame, hdEndFrame, hdGetDoublev, hdGetIntegerv, hdSetDoublev, hdGetError,
 * hdStopScheduler, hdDisableDevice) plus the few the pspm adapter adds (hdDisable, hdIsEnabled,
 * hdMakeCurrentDevice, hdUnschedule), and stub_* controls/getters for the tests.
 *
 * The device: one 3-axis point in mm.  A 1 kHz scheduler thread integrates the force rendered
 * in the last frame on a point mass (stub_set_mass; mass <= 0 keeps the state fixed, which gives
 * exactly known positions/velocities), then runs the scheduled callbacks.  Forces are zeroed at
 * every hdBeginFrame and rendered at hdEndFrame while HD_FORCE_OUTPUT is enabled, so a client
 * must set HD_CURRENT_FORCE in every frame.  Errors form a one-deep stack read by hdGetError.
 * stub_misuse() counts calls made in the wrong state (set outside a frame, nested frames,
 * disabling the device while its scheduler runs, ...): a correct client leaves it at 0. */
#include <pthread.h>
#include <string.h>
#include <time.h>

typedef unsigned int HHD;
typedef unsigned int HDenum;
typedef unsigned int HDerror;
typedef unsigned int HDCallbackCode;
typedef unsigned long HDSchedulerHandle;
typedef HDCallbackCode (*HDSchedulerCallback)(void *);
typedef struct { HDerror errorCode; int internalErrorCode; HHD hHD; } HDErrorInfo;

#define HD_INVALID_HANDLE 0xFFFFFFFFu
#define HD_CALLBACK_DONE 0
#define HD_INVALID_ENUM 0x0100
#define HD_INVALID_OPERATION 0x0103
#define HD_DEVICE_FAULT 0x0300
#define HD_DEVICE_ALREADY_INITIATED 0x0301
#define HD_ILLEGAL_BEGIN 0x0400
#define HD_ILLEGAL_END 0x0401
#define HD_CURRENT_BUTTONS 0x2000
#define HD_CURRENT_POSITION 0x2050
#define HD_CURRENT_VELOCITY 0x2051
#define HD_CURRENT_TRANSFORM 0x2052
#define HD_DEVICE_MODEL_TYPE 0x2501
#define HD_DEVICE_VENDOR 0x2503
#define HD_INPUT_DOF 0x2553
#define HD_OUTPUT_DOF 0x2554
#define HD_NOMINAL_MAX_FORCE 0x2603
#define HD_CURRENT_FORCE 0x2700
#define HD_FORCE_OUTPUT 0x4000
#define NCB 8
#define DT 1e-3

static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
static double pos[3], vel[3], frame_force[3], out_force[3], last_set[3];
static double mass = 0.0, max_force = 3.3;
static int device_open, force_enabled, in_frame, running, paused, fail_init, misuse;
static long ticks, frames;
static HDerror err;
static char init_name[128];
static HDSchedulerCallback cbs[NCB];
static void *cbdata[NCB];
static pthread_t thread;

static void set_err(HDerror e) { err = e; }

/* ---- scheduler ---------------------------------------------------------------------------- */
static void *servo(void *arg) {
    (void)arg;
    struct timespec period = {0, 1000000};
    for (;;) {
        HDSchedulerCallback run[NCB];
        void *data[NCB];
        pthread_mutex_lock(&mu);
        if (!running) { pthread_mutex_unlock(&mu); break; }
        int active = !paused;
        if (active) {
            for (int i = 0; i < 3; i++) {
                if (mass > 0.0) {
                    vel[i] += out_force[i] / mass * DT * 1000.0;   /* N / kg -> mm/s per tick */
                    pos[i] += vel[i] * DT;
                }
            }
            ticks++;
        }
        memcpy(run, cbs, sizeof run);
        memcpy(data, cbdata, sizeof data);
        pthread_mutex_unlock(&mu);
        for (int k = 0; active && k < NCB; k++) {
            if (run[k] && run[k](data[k]) == HD_CALLBACK_DONE) {
                pthread_mutex_lock(&mu);
                if (cbs[k] == run[k]) cbs[k] = 0;
                pthread_mutex_unlock(&mu);
            }
        }
        nanosleep(&period, 0);
    }
    return 0;
}

void hdStartScheduler(void) {
    pthread_mutex_lock(&mu);
    int start = !running;
    if (!device_open) misuse++;
    running = 1;
    pthread_mutex_unlock(&mu);
    if (start) pthread_create(&thread, 0, servo, 0);
}

void hdStopScheduler(void) {
    pthread_mutex_lock(&mu);
    int stop = running;
    running = 0;
    pthread_mutex_unlock(&mu);
    if (stop) pthread_join(thread, 0);
}

HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *user, unsigned short prio) {
    (void)prio;
    pthread_mutex_lock(&mu);
    for (int k = 0; k < NCB; k++) {
        if (!cbs[k]) { cbs[k] = cb; cbdata[k] = user; pthread_mutex_unlock(&mu); return k + 1; }
    }
    set_err(0x0501);   /* HD_SCHEDULER_FULL */
    pthread_mutex_unlock(&mu);
    return 0;
}

/* simplified: runs the callback once in the calling thread */
void hdScheduleSynchronous(HDSchedulerCallback cb, void *user, unsigned short prio) {
    (void)prio;
    cb(user);
}

void hdUnschedule(HDSchedulerHandle h) {
    pthread_mutex_lock(&mu);
    if (h >= 1 && h <= NCB) cbs[h - 1] = 0;
    pthread_mutex_unlock(&mu);
}

/* ---- device ------------------------------------------------------------------------------- */
HHD hdInitDevice(const char *name) {
    pthread_mutex_lock(&mu);
    strncpy(init_name, name ? name : "(null)", sizeof init_name - 1);
    HHD h = 1;
    if (fail_init) { set_err(HD_DEVICE_FAULT); h = HD_INVALID_HANDLE; }
    else if (device_open) { set_err(HD_DEVICE_ALREADY_INITIATED); h = HD_INVALID_HANDLE; }
    else device_open = 1;
    pthread_mutex_unlock(&mu);
    return h;
}

void hdDisableDevice(HHD h) {
    pthread_mutex_lock(&mu);
    if (running || h != 1) misuse++;
    device_open = 0;
    force_enabled = 0;
    memset(out_force, 0, sizeof out_force);
    pthread_mutex_unlock(&mu);
}

HHD hdGetCurrentDevice(void) { return device_open ? 1 : HD_INVALID_HANDLE; }
void hdMakeCurrentDevice(HHD h) { if (h != 1) { pthread_mutex_lock(&mu); misuse++; pthread_mutex_unlock(&mu); } }

void hdEnable(HDenum cap) {
    pthread_mutex_lock(&mu);
    if (cap == HD_FORCE_OUTPUT) force_enabled = 1;
    pthread_mutex_unlock(&mu);
}

void hdDisable(HDenum cap) {
    pthread_mutex_lock(&mu);
    if (cap == HD_FORCE_OUTPUT) { force_enabled = 0; memset(out_force, 0, sizeof out_force); }
    pthread_mutex_unlock(&mu);
}

unsigned char hdIsEnabled(HDenum cap) { return cap == HD_FORCE_OUTPUT ? (unsigned char)force_enabled : 0; }

const char *hdGetString(HDenum what) {
    if (what == HD_DEVICE_MODEL_TYPE) return "pspm stub PHANTOM";
    if (what == HD_DEVICE_VENDOR) return "pspm tests";
    return "";
}

HDErrorInfo hdGetError(void) {
    pthread_mutex_lock(&mu);
    HDErrorInfo info = {err, 0, 1};
    err = 0;
    pthread_mutex_unlock(&mu);
    return info;
}

void hdBeginFrame(HHD h) {
    pthread_mutex_lock(&mu);
    if (in_frame) { misuse++; set_err(HD_ILLEGAL_BEGIN); }
    if (h != 1) misuse++;
    in_frame = 1;
    memset(frame_force, 0, sizeof frame_force);
    pthread_mutex_unlock(&mu);
}

void hdEndFrame(HHD h) {
    pthread_mutex_lock(&mu);
    if (!in_frame) { misuse++; set_err(HD_ILLEGAL_END); }
    if (h != 1) misuse++;
    in_frame = 0;
    frames++;
    for (int i = 0; i < 3; i++) out_force[i] = force_enabled ? frame_force[i] : 0.0;
    pthread_mutex_unlock(&mu);
}

void hdGetDoublev(HDenum what, double *v) {
    pthread_mutex_lock(&mu);
    switch (what) {
    case HD_CURRENT_POSITION: memcpy(v, pos, sizeof pos); break;
    case HD_CURRENT_VELOCITY: memcpy(v, vel, sizeof vel); break;
    case HD_CURRENT_FORCE: memcpy(v, frame_force, sizeof frame_force); break;
    case HD_NOMINAL_MAX_FORCE: v[0] = max_force; break;
    case HD_CURRENT_TRANSFORM:   /* column-major 4x4, identity rotation */
        memset(v, 0, 16 * sizeof *v);
        v[0] = v[5] = v[10] = v[15] = 1.0;
        v[12] = pos[0]; v[13] = pos[1]; v[14] = pos[2];
        break;
    default: set_err(HD_INVALID_ENUM);
    }
    pthread_mutex_unlock(&mu);
}

void hdGetIntegerv(HDenum what, int *v) {
    pthread_mutex_lock(&mu);
    switch (what) {
    case HD_CURRENT_BUTTONS: v[0] = 0; break;
    case HD_INPUT_DOF: v[0] = 6; break;
    case HD_OUTPUT_DOF: v[0] = 3; break;
    default: set_err(HD_INVALID_ENUM);
    }
    pthread_mutex_unlock(&mu);
}

void hdSetDoublev(HDenum what, const double *v) {
    pthread_mutex_lock(&mu);
    if (what == HD_CURRENT_FORCE) {
        if (!in_frame) { misuse++; set_err(HD_INVALID_OPERATION); }
        memcpy(frame_force, v, sizeof frame_force);
        memcpy(last_set, v, sizeof last_set);
    } else {
        set_err(HD_INVALID_ENUM);
    }
    pthread_mutex_unlock(&mu);
}

/* ---- test controls and getters ------------------------------------------------------------ */
void stub_set_state(const double *p, const double *v) {
    pthread_mutex_lock(&mu); memcpy(pos, p, sizeof pos); memcpy(vel, v, sizeof vel); pthread_mutex_unlock(&mu);
}
void stub_get_state(double *p, double *v) {
    pthread_mutex_lock(&mu); memcpy(p, pos, sizeof pos); memcpy(v, vel, sizeof vel); pthread_mutex_unlock(&mu);
}
void stub_get_force(double *f) { pthread_mutex_lock(&mu); memcpy(f, out_force, sizeof out_force); pthread_mutex_unlock(&mu); }
void stub_get_last_set(double *f) { pthread_mutex_lock(&mu); memcpy(f, last_set, sizeof last_set); pthread_mutex_unlock(&mu); }
void stub_set_mass(double m) { pthread_mutex_lock(&mu); mass = m; pthread_mutex_unlock(&mu); }
void stub_set_max_force(double f) { pthread_mutex_lock(&mu); max_force = f; pthread_mutex_unlock(&mu); }
void stub_set_paused(int p) { pthread_mutex_lock(&mu); paused = p; pthread_mutex_unlock(&mu); }
void stub_set_fail_init(int f) { pthread_mutex_lock(&mu); fail_init = f; pthread_mutex_unlock(&mu); }
void stub_inject_error(unsigned int e) { pthread_mutex_lock(&mu); set_err(e); pthread_mutex_unlock(&mu); }
const char *stub_init_name(void) { return init_name; }
long stub_ticks(void) { return ticks; }
long stub_frames(void) { return frames; }
int stub_device_open(void) { return device_open; }
int stub_force_enabled(void) { return force_enabled; }
int stub_scheduler_running(void) { return running; }
int stub_misuse(void) { return misuse; }
