/*
 * aorta_shim.h — C API of the aorta shim (libaorta_shim.so, crate services/shim).
 *
 * A C or C++ robot controller joins the aorta zenoh network with it: it publishes RobotState on
 * aorta/<site>/<cell>/robot/state and receives TwistCommand (robot/cmd/twist) and EStop (estop).
 * Messages are the protobuf types of proto/aorta/v1; the shim encodes, decodes and validates
 * them (NaN, non-unit quaternions, wrong sizes are rejected and counted, never delivered).
 *
 * Units are SI: m, s, rad, N. Quaternions are (w, x, y, z). Stamps are ns since the Unix epoch.
 *
 * Threads: every function may be called from any thread. Callbacks run on a zenoh thread; keep
 * them short (copy the command, return) and do not call aorta_close from inside one.
 *
 * Errors: functions return NULL or a negative value and set a per-thread message readable with
 * aorta_last_error().
 */
#ifndef AORTA_SHIM_H
#define AORTA_SHIM_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Robot modes, as in aorta.v1.RobotMode. */
enum aorta_robot_mode {
    AORTA_MODE_IDLE = 1,
    AORTA_MODE_IMPEDANCE = 2,
    AORTA_MODE_TWIST = 3,
    AORTA_MODE_HOLD = 4,
    AORTA_MODE_ESTOP = 5
};

/* An open zenoh session (opaque). */
typedef struct aorta_session aorta_session;

/* Robot state to publish (aorta.v1.RobotState). */
typedef struct aorta_robot_state {
    uint64_t stamp_ns;
    uint64_t seq;
    size_t n_joints;                  /* at most 32 */
    const double *joint_positions;    /* n_joints values (rad or m); may be NULL if n_joints is 0 */
    const double *joint_velocities;   /* n_joints values, or NULL for zeros */
    const char *const *joint_names;   /* n_joints UTF-8 names, or NULL for "joint_1" … */
    double position[3];               /* TCP in the base frame, m */
    double orientation[4];            /* w, x, y, z (unit) */
    double linear_velocity[3];        /* m/s */
    double angular_velocity[3];       /* rad/s */
    double contact_force[3];          /* force of the tissue on the probe, base frame, N */
    int32_t mode;                     /* enum aorta_robot_mode */
    double force_cap_n;               /* contact-force cap the controller enforces, N */
    const char *fault;                /* NULL, or one fault code such as "watchdog" */
} aorta_robot_state;

/* A received twist command (aorta.v1.TwistCommand), already validated. */
typedef struct aorta_twist {
    uint64_t stamp_ns;
    uint64_t seq;
    double linear[3];                 /* m/s, base frame, at the TCP */
    double angular[3];                /* rad/s */
} aorta_twist;

/* A received e-stop (aorta.v1.EStop). engaged = 1: stop and latch; 0: reset request. */
typedef struct aorta_estop {
    uint64_t stamp_ns;
    int32_t engaged;
    const char *source;               /* valid during the callback only */
    const char *reason;               /* valid during the callback only */
} aorta_estop;

typedef void (*aorta_twist_callback)(const aorta_twist *twist, void *user);
typedef void (*aorta_estop_callback)(const aorta_estop *estop, void *user);

/*
 * Opens a session under the liveliness name `service` (alive/<service>) from a configuration
 * string in the services' TOML format (site, cell, [zenoh] mode/connect/listen …; missing keys
 * take their defaults, unknown keys are errors naming the key), e.g.
 *   "cell = \"cell0\"\n[zenoh]\nconnect = [\"tcp/127.0.0.1:7447\"]\n"
 * Returns NULL on error (see aorta_last_error).
 */
aorta_session *aorta_open(const char *service, const char *config_toml);

/* Closes the session (withdraws its subscriptions and liveliness token). NULL is ignored. */
void aorta_close(aorta_session *session);

/* Publishes a robot state. Returns 0, or -1 (invalid state, closed network …). */
int aorta_publish_robot_state(aorta_session *session, const aorta_robot_state *state);

/* Calls `callback(twist, user)` for every valid twist command. Returns 0 or -1. */
int aorta_subscribe_twist(aorta_session *session, aorta_twist_callback callback, void *user);

/* Calls `callback(estop, user)` for every valid e-stop message. Returns 0 or -1. */
int aorta_subscribe_estop(aorta_session *session, aorta_estop_callback callback, void *user);

/* Messages received by this session that failed to decode or validate (dropped), or -1. */
int64_t aorta_rejected_count(const aorta_session *session);

/* The last error on this thread, or "" if none. Valid until the next shim call on this thread. */
const char *aorta_last_error(void);

#ifdef __cplusplus
}
#endif

#endif /* AORTA_SHIM_H */
