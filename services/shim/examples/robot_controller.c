/*
 * robot_controller.c — a C robot controller on the aorta network through the shim.
 *
 * It stands in for vendor controller code: at 100 Hz it integrates the latest twist command
 * into its TCP position (speed capped at 0.25 m/s), holds when no fresh twist arrived within
 * 50 ms while moving (watchdog), latches e-stops until a reset, and publishes RobotState every
 * cycle. The Rust services see it as a robot with driver "shim".
 *
 * Build:  gcc -std=c11 -Wall -Wextra -I services/shim/include \
 *             services/shim/examples/robot_controller.c -L target/debug -laorta_shim -lpthread
 * Usage:  robot_controller ENDPOINT SITE CELL SECONDS
 *         e.g. robot_controller tcp/127.0.0.1:7447 local cell0 10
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

int main(int argc, char **argv) {
    if (argc != 5) {
        fprintf(stderr, "usage: %s ENDPOINT SITE CELL SECONDS\n", argv[0]);
        return 2;
    }
    double seconds = atof(argv[4]);
    if (!(seconds > 0.0 && seconds <= 3600.0)) {
        fprintf(stderr, "SECONDS must be in (0, 3600]\n");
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
        double v[3] = {0.0, 0.0, 0.0};
        if (stopped) {
            state.mode = AORTA_MODE_ESTOP;
            state.fault = "estop";
        } else if (fresh) {
            state.mode = AORTA_MODE_TWIST;
            double speed = sqrt(twist.linear[0] * twist.linear[0] + twist.linear[1] * twist.linear[1] +
                                twist.linear[2] * twist.linear[2]);
            double scale = speed > MAX_SPEED_M_S ? MAX_SPEED_M_S / speed : 1.0;
            for (int i = 0; i < 3; i++) {
                v[i] = twist.linear[i] * scale;
                position[i] += v[i] * (PERIOD_NS * 1e-9);
            }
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
        state.orientation[0] = 0.0; /* probe facing down: 180° about the base (x - y) diagonal */
        state.orientation[1] = 0.7071067811865476;
        state.orientation[2] = -0.7071067811865476;
        state.orientation[3] = 0.0;
        memcpy(state.linear_velocity, v, sizeof v);
        state.force_cap_n = 20.0;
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
