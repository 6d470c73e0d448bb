/*
 * robot_controller.c — a C robot controller on the aorta network through the shim.
 *
 * It stands in for vendor controller code: at 100 Hz it integrates the latest twist command
 * into its TCP pose (speed capped at 0.25 m/s and 1 rad/s), holds when no fresh twist arrived
 * within 50 ms while moving (watchdog), latches e-stops until a reset, enforces its contact
 * force cap (no motion deeper into the body above the cap, backing off above 1.25 x the cap),
 * and publishes RobotState every cycle. The Rust services see it as a robot with driver "shim".
 *
 * With SKIN_Z_M and STIFFNESS_N_PER_MM it reads its force sensor from a simulated abdomen: the
 * skin a horizontal plane at SKIN_Z_M (base frame), the force for an indentation d the one
 * aorta_sim::tissue::contact_force_n gives, -k * D * ln(1 - d / D) with D = 45 mm. Run
 * `aorta sim scanner` beside it for the ultrasound frames, and the whole exam runs on it.
 *
 * Build:  gcc -std=c11 -Wall -Wextra -I services/shim/include \
 *             services/shim/examples/robot_controller.c -L target/debug -laorta_shim -lpthread -lm
 * Usage:  robot_controller ENDPOINT SITE CELL SECONDS [SKIN_Z_M STIFFNESS_N_PER_MM]
 *         e.g. robot_controller tcp/127.0.0.1:7447 local cell0 10
 *              robot_controller tcp/127.0.0.1:7447 local cell0 300 0.25 0.45
 */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "aorta_shim.h"

#define PERIOD_NS 10000000LL /* 100 Hz */
#define WATCHDOG_NS 50000000LL
#define MAX_SPEED_M_S 0.25
#define MAX_ANGULAR_SPEED_RAD_S 1.0
#define FORCE_CAP_N 20.0
#define BACKOFF_SPEED_M_S 0.02
#define MAX_INDENTATION_MM 45.0

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static aorta_twist last_twist;
static int have_twist;
static long long twist_rx_ns;
static int estop_latched;
static unsigned twists_received, estops_received;

static long long now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (long long)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* Runs on a zenoh thread: copy and return. */
static void on_twist(const aorta_twist *twist, void *user) {
    (void)user;
    pthread_mutex_lock(&lock);
    last_twist = *twist;
    have_twist = 1;
    twist_rx_ns = now_ns();
    twists_received++;
    pthread_mutex_unlock(&lock);
}

static void on_estop(const aorta_estop *estop, void *user) {
    (void)user;
    pthread_mutex_lock(&lock);
    estop_latched = estop->engaged ? 1 : 0;
    if (estop->engaged) {
        have_twist = 0; /* a reset does not resume the old motion */
    }
    estops_received++;
    pthread_mutex_unlock(&lock);
    fprintf(stderr, "robot_controller: e-stop %s by %s (%s)\n", estop->engaged ? "engaged" : "reset", estop->source,
            estop->reason);
}

/* The simulated force sensor: the abdomen's push on the probe, N (0 without a body). */
static double contact_force_n(const double *position, double skin_z_m, double stiffness_n_per_mm) {
    double d = (skin_z_m - position[2]) * 1000.0;
    if (!(d > 0.0)) {
        return 0.0;
    }
    if (d > MAX_INDENTATION_MM * 0.999) {
        d = MAX_INDENTATION_MM * 0.999;
    }
    return -stiffness_n_per_mm * MAX_INDENTATION_MM * log(1.0 - d / MAX_INDENTATION_MM);
}

/* q <- exp(w dt / 2) * q: the orientation after turning at w (base frame) for dt. */
static void rotate(double q[4], const double w[3], double dt) {
    double speed = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    double angle = speed * dt;
    if (angle < 1e-12) {
        return;
    }
    double s = sin(angle / 2.0) / speed, c = cos(angle / 2.0);
    double d[4] = {c, w[0] * s, w[1] * s, w[2] * s};
    double r[4] = {
        d[0] * q[0] - d[1] * q[1] - d[2] * q[2] - d[3] * q[3],
        d[0] * q[1] + d[1] * q[0] + d[2] * q[3] - d[3] * q[2],
        d[0] * q[2] - d[1] * q[3] + d[2] * q[0] + d[3] * q[1],
        d[0] * q[3] + d[1] * q[2] - d[2] * q[1] + d[3] * q[0],
    };
    double n = sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]);
    for (int i = 0; i < 4; i++) {
        q[i] = r[i] / n;
    }
}

int main(int argc, char **argv) {
    if (argc != 5 && argc != 7) {
        fprintf(stderr, "usage: %s ENDPOINT SITE CELL SECONDS [SKIN_Z_M STIFFNESS_N_PER_MM]\n", argv[0]);
        return 2;
    }
    double seconds = atof(argv[4]);
    if (!(seconds > 0.0 && seconds <= 3600.0)) {
        fprintf(stderr, "SECONDS must be in (0, 3600]\n");
        return 2;
    }
    int body = argc == 7;
    double skin_z_m = body ? atof(argv[5]) : 0.0, stiffness = body ? atof(argv[6]) : 0.0;
    if (body && !(skin_z_m > -1.0 && skin_z_m < 2.0 && stiffness > 0.0 && stiffness < 100.0)) {
        fprintf(stderr, "SKIN_Z_M must be in (-1, 2) m and STIFFNESS_N_PER_MM in (0, 100)\n");
        return 2;
    }
    char config[1024];
    int n = snprintf(config, sizeof config, "site = \"%s\"\ncell = \"%s\"\n[zenoh]\nmode = \"client\"\nconnect = [\"%s\"]\n",
                     argv[2], argv[3], argv[1]);
    if (n < 0 || (size_t)n >= sizeof config) {
        fprintf(stderr, "arguments too long\n");
        return 2;
    }
    aorta_session *session = aorta_open("shim-controller", config);
    if (session == NULL) {
        fprintf(stderr, "aorta_open: %s\n", aorta_last_error());
        return 1;
    }
    if (aorta_subscribe_twist(session, on_twist, NULL) != 0 || aorta_subscribe_estop(session, on_estop, NULL) != 0) {
        fprintf(stderr, "subscribe: %s\n", aorta_last_error());
        aorta_close(session);
        return 1;
    }

    static const char *names[7] = {"lbr_A1", "lbr_A2", "lbr_A3", "lbr_A4", "lbr_A5", "lbr_A6", "lbr_A7"};
    double joints[7] = {0.0, 0.6, 0.0, -1.4, 0.0, 1.0, 0.0};
    double position[3] = {0.55, 0.0, 0.28};
    /* Probe facing down: 180 degrees about the base (x - y) diagonal. */
    double orientation[4] = {0.0, 0.7071067811865476, -0.7071067811865476, 0.0};
    unsigned published = 0, publish_errors = 0;
    long long cycles = (long long)(seconds * 1e9 / PERIOD_NS);
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);

    for (long long k = 0; k < cycles; k++) {
        pthread_mutex_lock(&lock);
        aorta_twist twist = last_twist;
        int fresh = have_twist && now_ns() - twist_rx_ns <= WATCHDOG_NS;
        int stale = have_twist && !fresh;
        int stopped = estop_latched;
        pthread_mutex_unlock(&lock);

        aorta_robot_state state;
        memset(&state, 0, sizeof state);
        double v[3] = {0.0, 0.0, 0.0}, w[3] = {0.0, 0.0, 0.0};
        double force = body ? contact_force_n(position, skin_z_m, stiffness) : 0.0;
        if (stopped) {
            state.mode = AORTA_MODE_ESTOP;
            state.fault = "estop";
        } else if (fresh) {
            state.mode = AORTA_MODE_TWIST;
            double speed = sqrt(twist.linear[0] * twist.linear[0] + twist.linear[1] * twist.linear[1] +
                                twist.linear[2] * twist.linear[2]);
            double scale = speed > MAX_SPEED_M_S ? MAX_SPEED_M_S / speed : 1.0;
            double turn = sqrt(twist.angular[0] * twist.angular[0] + twist.angular[1] * twist.angular[1] +
                               twist.angular[2] * twist.angular[2]);
            double turn_scale = turn > MAX_ANGULAR_SPEED_RAD_S ? MAX_ANGULAR_SPEED_RAD_S / turn : 1.0;
            for (int i = 0; i < 3; i++) {
                v[i] = twist.linear[i] * scale;
                w[i] = twist.angular[i] * turn_scale;
            }
            /* The force cap holds here, at the actuator: never deeper above it, back off well above it. */
            if (force > FORCE_CAP_N && v[2] < 0.0) {
                v[2] = 0.0;
            }
            if (force > 1.25 * FORCE_CAP_N) {
                v[2] = BACKOFF_SPEED_M_S;
            }
            for (int i = 0; i < 3; i++) {
                position[i] += v[i] * (PERIOD_NS * 1e-9);
            }
            rotate(orientation, w, PERIOD_NS * 1e-9);
        } else if (stale) {
            state.mode = AORTA_MODE_HOLD;
            state.fault = "watchdog";
        } else {
            state.mode = AORTA_MODE_IDLE;
        }
        state.stamp_ns = (uint64_t)now_ns();
        state.seq = (uint64_t)k + 1;
        state.n_joints = 7;
        state.joint_positions = joints;
        state.joint_names = names;
        memcpy(state.position, position, sizeof position);
        memcpy(state.orientation, orientation, sizeof orientation);
        memcpy(state.linear_velocity, v, sizeof v);
        memcpy(state.angular_velocity, w, sizeof w);
        state.contact_force[2] = force; /* the abdomen pushes the probe up */
        state.force_cap_n = FORCE_CAP_N;
        if (aorta_publish_robot_state(session, &state) == 0) {
            published++;
        } else if (publish_errors++ == 0) {
            fprintf(stderr, "publish: %s\n", aorta_last_error());
        }

        next.tv_nsec += PERIOD_NS;
        while (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec += 1;
        }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
    }

    pthread_mutex_lock(&lock);
    printf("twists=%u estops=%u published=%u publish_errors=%u rejected=%lld x=%.4f\n", twists_received,
           estops_received, published, publish_errors, (long long)aorta_rejected_count(session), position[0]);
    pthread_mutex_unlock(&lock);
    aorta_close(session);
    return publish_errors == 0 ? 0 : 1;
}
