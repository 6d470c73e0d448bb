//! The aorta C shim: a C ABI (`libaorta_shim.so` + `include/aorta_shim.h`) through which C and
//! C++ robot controllers join the aorta zenoh network — publish `RobotState`, receive
//! `TwistCommand` and `EStop` — with the same encoding, validation and key expressions as the
//! Rust services (DESIGN §2). `examples/robot_controller.c` is a controller loop that uses it.
//!
//! Every exported function catches panics (none may cross into C), checks its pointers and
//! reports errors through a per-thread message ([`aorta_last_error`]).
#![allow(unsafe_code)] // This crate is the C ABI; each unsafe block states what the caller guarantees.

use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char, c_void};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Mutex;
use std::time::Duration;

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, NodeConfig, Shutdown, Subscription, TypedPublisher};

/// How long [`aorta_open`] waits for the network (a router in client mode).
pub const OPEN_TIMEOUT: Duration = Duration::from_secs(10);

/// Most joints in a state (the wire limit).
pub const MAX_JOINTS: usize = aorta_proto::validate::MAX_JOINTS;

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_error(message: &str) {
    let c = CString::new(message.replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = c);
}

/// Runs `f`, turning errors and panics into the thread's last error and `fallback`.
fn guard<T>(fallback: T, f: impl FnOnce() -> Result<T, String>) -> T {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => {
            set_error("");
            v
        }
        Ok(Err(e)) => {
            set_error(&e);
            fallback
        }
        Err(_) => {
            set_error("internal error (panic) in the aorta shim");
            fallback
        }
    }
}

/// A NUL-terminated UTF-8 string argument.
///
/// # Safety
/// `p` is NULL or points to a NUL-terminated string that outlives the call.
unsafe fn text<'a>(p: *const c_char, what: &str) -> Result<&'a str, String> {
    if p.is_null() {
        return Err(format!("{what} is NULL"));
    }
    // SAFETY: non-NULL and NUL-terminated by the caller's contract.
    unsafe { CStr::from_ptr(p) }.to_str().map_err(|_| format!("{what} is not UTF-8"))
}

/// The C user pointer, handed back unchanged to the callback.
#[derive(Clone, Copy)]
struct UserData(*mut c_void);
// SAFETY: the shim never dereferences it; the header documents that callbacks run on a zenoh
// thread, so the C side owns the synchronisation of what it points to.
unsafe impl Send for UserData {}
// SAFETY: as above.
unsafe impl Sync for UserData {}

/// An open session (`aorta_session` in C).
pub struct Session {
    runtime: tokio::runtime::Runtime,
    node: Option<Node>,
    state: TypedPublisher<v1::RobotState>,
    subscriptions: Mutex<Vec<Subscription>>,
    shutdown: Shutdown,
}

fn open(service: &str, config_toml: &str) -> Result<Box<Session>, String> {
    let config = NodeConfig::from_toml_str(config_toml).map_err(|e| e.to_string())?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("aorta-shim")
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the shim's runtime: {e}"))?;
    let shutdown = Shutdown::new();
    let started = runtime
        .block_on(async { tokio::time::timeout(OPEN_TIMEOUT, Node::start(service, &config, shutdown.clone())).await });
    let node = match started {
        Ok(r) => r.map_err(|e| e.to_string())?,
        Err(_) => {
            shutdown.trigger();
            return Err(format!(
                "no zenoh network within {} s (endpoints {:?})",
                OPEN_TIMEOUT.as_secs(),
                config.zenoh.connect
            ));
        }
    };
    let state = runtime.block_on(node.publisher::<v1::RobotState>(Topic::RobotState)).map_err(|e| e.to_string())?;
    Ok(Box::new(Session { runtime, node: Some(node), state, subscriptions: Mutex::new(Vec::new()), shutdown }))
}

/// Opens a session named `service` from a TOML configuration string; NULL on error.
///
/// # Safety
/// `service` and `config_toml` are NULL or NUL-terminated strings.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aorta_open(service: *const c_char, config_toml: *const c_char) -> *mut Session {
    guard(std::ptr::null_mut(), || {
        // SAFETY: forwarded caller contract.
        let service = unsafe { text(service, "service") }?;
        // SAFETY: forwarded caller contract.
        let config = unsafe { text(config_toml, "config_toml") }?;
        open(service, config).map(Box::into_raw)
    })
}

/// Closes a session; NULL is ignored.
///
/// # Safety
/// `session` is NULL or a pointer from [`aorta_open`] not closed before, and no other thread
/// uses it during or after the call.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aorta_close(session: *mut Session) {
    guard((), || {
        if session.is_null() {
            return Ok(());
        }
        // SAFETY: from Box::into_raw in aorta_open, closed once (caller contract).
        let mut s = unsafe { Box::from_raw(session) };
        s.subscriptions.lock().map(|mut v| v.clear()).unwrap_or_default();
        s.shutdown.trigger();
        if let Some(node) = s.node.take() {
            s.runtime.block_on(node.close());
        }
        Ok(())
    })
}

/// # Safety
/// `session` is NULL or a live pointer from [`aorta_open`].
unsafe fn session_ref<'a>(session: *const Session) -> Result<&'a Session, String> {
    // SAFETY: caller contract.
    unsafe { session.as_ref() }.ok_or_else(|| "session is NULL".to_owned())
}

/// The C struct `aorta_robot_state`.
#[repr(C)]
pub struct CRobotState {
    stamp_ns: u64,
    seq: u64,
    n_joints: usize,
    joint_positions: *const f64,
    joint_velocities: *const f64,
    joint_names: *const *const c_char,
    position: [f64; 3],
    orientation: [f64; 4],
    linear_velocity: [f64; 3],
    angular_velocity: [f64; 3],
    contact_force: [f64; 3],
    mode: i32,
    force_cap_n: f64,
    fault: *const c_char,
}

fn vec3(v: [f64; 3]) -> Option<v1::Vector3> {
    Some(v1::Vector3 { x: v[0], y: v[1], z: v[2] })
}

/// Builds the wire message from the C struct.
///
/// # Safety
/// The pointers in `c` are NULL or valid for `n_joints` elements / NUL-terminated strings.
unsafe fn robot_state(c: &CRobotState) -> Result<v1::RobotState, String> {
    let n = c.n_joints;
    if n > MAX_JOINTS {
        return Err(format!("n_joints = {n} is more than {MAX_JOINTS}"));
    }
    let slice = |p: *const f64, what: &str| -> Result<Vec<f64>, String> {
        if n == 0 {
            return Ok(Vec::new());
        }
        if p.is_null() {
            return Err(format!("{what} is NULL with n_joints = {n}"));
        }
        // SAFETY: non-NULL and valid for n elements (caller contract).
        Ok(unsafe { std::slice::from_raw_parts(p, n) }.to_vec())
    };
    let positions = slice(c.joint_positions, "joint_positions")?;
    let velocities = if c.joint_velocities.is_null() { vec![0.0; n] } else { slice(c.joint_velocities, "")? };
    let names = if c.joint_names.is_null() {
        (1..=n).map(|i| format!("joint_{i}")).collect()
    } else {
        // SAFETY: valid for n pointers (caller contract).
        let ptrs = unsafe { std::slice::from_raw_parts(c.joint_names, n) };
        ptrs.iter()
            .enumerate()
            // SAFETY: each a NUL-terminated string (caller contract).
            .map(|(i, p)| unsafe { text(*p, &format!("joint_names[{i}]")) }.map(str::to_owned))
            .collect::<Result<Vec<_>, _>>()?
    };
    let faults = if c.fault.is_null() {
        Vec::new()
    } else {
        // SAFETY: NUL-terminated (caller contract).
        let code = unsafe { text(c.fault, "fault") }?;
        vec![v1::RobotFault { code: code.to_owned(), message: String::new() }]
    };
    let o = c.orientation;
    Ok(v1::RobotState {
        header: Some(v1::Header { stamp_ns: c.stamp_ns, seq: c.seq, frame_id: "base".into() }),
        joint_names: names,
        joint_positions: positions,
        joint_velocities: velocities,
        ee_pose: Some(v1::Pose {
            position: vec3(c.position),
            orientation: Some(v1::Quaternion { w: o[0], x: o[1], y: o[2], z: o[3] }),
        }),
        ee_twist: Some(v1::Twist { linear: vec3(c.linear_velocity), angular: vec3(c.angular_velocity) }),
        contact_wrench: Some(v1::Wrench { force: vec3(c.contact_force), torque: vec3([0.0; 3]) }),
        mode: c.mode,
        faults,
        force_cap_n: c.force_cap_n,
        driver: "shim".into(),
        // The C controller reports its TCP only; consumers fall back to ee_pose.
        equilibrium_pose: None,
    })
}

/// Publishes a robot state; 0 or -1.
///
/// # Safety
/// `session` is a live session; `state` is NULL or a valid `aorta_robot_state` whose pointers
/// follow the header's rules.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aorta_publish_robot_state(session: *mut Session, state: *const CRobotState) -> i32 {
    guard(-1, || {
        // SAFETY: caller contract.
        let s = unsafe { session_ref(session) }?;
        // SAFETY: caller contract.
        let c = unsafe { state.as_ref() }.ok_or("state is NULL")?;
        // SAFETY: caller contract.
        let msg = unsafe { robot_state(c) }?;
        s.runtime.block_on(s.state.put(&msg)).map_err(|e| e.to_string())?;
        Ok(0)
    })
}

/// The C struct `aorta_twist`.
#[repr(C)]
pub struct CTwist {
    stamp_ns: u64,
    seq: u64,
    linear: [f64; 3],
    angular: [f64; 3],
}

/// The C struct `aorta_estop`.
#[repr(C)]
pub struct CEStop {
    stamp_ns: u64,
    engaged: i32,
    source: *const c_char,
    reason: *const c_char,
}

/// C callback types.
pub type TwistCallback = Option<unsafe extern "C" fn(*const CTwist, *mut c_void)>;
/// C callback types.
pub type EStopCallback = Option<unsafe extern "C" fn(*const CEStop, *mut c_void)>;

fn xyz(v: &Option<v1::Vector3>) -> [f64; 3] {
    v.as_ref().map_or([0.0; 3], |v| [v.x, v.y, v.z])
}

fn keep(s: &Session, sub: Subscription) -> Result<i32, String> {
    s.subscriptions.lock().map_err(|_| "session lock poisoned".to_owned())?.push(sub);
    Ok(0)
}

/// Subscribes `session` to `topic`, handing each valid message to `deliver`.
///
/// # Safety
/// `session` is NULL or a live session.
unsafe fn subscribe<M: aorta_proto::WireMessage>(
    session: *mut Session,
    topic: Topic,
    deliver: impl Fn(M) + Send + Sync + 'static,
) -> Result<i32, String> {
    // SAFETY: caller contract.
    let s = unsafe { session_ref(session) }?;
    let node = s.node.as_ref().ok_or("session is closed")?;
    let sub = s.runtime.block_on(node.subscribe(topic, deliver)).map_err(|e| e.to_string())?;
    keep(s, sub)
}

/// Subscribes to twist commands; 0 or -1.
///
/// # Safety
/// `session` is a live session; `callback` is safe to call from another thread with `user`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aorta_subscribe_twist(
    session: *mut Session,
    callback: TwistCallback,
    user: *mut c_void,
) -> i32 {
    guard(-1, || {
        let cb = callback.ok_or("callback is NULL")?;
        let user = UserData(user);
        let deliver = move |m: v1::TwistCommand| {
            let h = m.header.clone().unwrap_or_default();
            let (linear, angular) =
                m.twist.as_ref().map_or(([0.0; 3], [0.0; 3]), |t| (xyz(&t.linear), xyz(&t.angular)));
            let c = CTwist { stamp_ns: h.stamp_ns, seq: h.seq, linear, angular };
            let u = user;
            // SAFETY: the caller registered a callback that accepts this pointer and `user`.
            let _ = catch_unwind(AssertUnwindSafe(|| unsafe { cb(&c, u.0) }));
        };
        // SAFETY: forwarded caller contract.
        unsafe { subscribe(session, Topic::TwistCommand, deliver) }
    })
}

/// Subscribes to e-stops; 0 or -1.
///
/// # Safety
/// As [`aorta_subscribe_twist`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aorta_subscribe_estop(
    session: *mut Session,
    callback: EStopCallback,
    user: *mut c_void,
) -> i32 {
    guard(-1, || {
        let cb = callback.ok_or("callback is NULL")?;
        let user = UserData(user);
        let deliver = move |m: v1::EStop| {
            let source = CString::new(m.source.replace('\0', " ")).unwrap_or_default();
            let reason = CString::new(m.reason.replace('\0', " ")).unwrap_or_default();
            let c = CEStop {
                stamp_ns: m.header.as_ref().map_or(0, |h| h.stamp_ns),
                engaged: i32::from(m.engaged),
                source: source.as_ptr(),
                reason: reason.as_ptr(),
            };
            let u = user;
            // SAFETY: as for twists; the strings live until the callback returns.
            let _ = catch_unwind(AssertUnwindSafe(|| unsafe { cb(&c, u.0) }));
        };
        // SAFETY: forwarded caller contract.
        unsafe { subscribe(session, Topic::EStop, deliver) }
    })
}

/// Messages this session dropped as malformed or invalid, or -1.
///
/// # Safety
/// `session` is NULL or a live session.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn aorta_rejected_count(session: *const Session) -> i64 {
    guard(-1, || {
        // SAFETY: caller contract.
        let s = unsafe { session_ref(session) }?;
        let node = s.node.as_ref().ok_or("session is closed")?;
        Ok(i64::try_from(node.stats().total_rejected()).unwrap_or(i64::MAX))
    })
}

/// The calling thread's last error ("" if none); valid until its next shim call.
#[unsafe(no_mangle)]
pub extern "C" fn aorta_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn last_error() -> String {
        // SAFETY: aorta_last_error returns a valid NUL-terminated string.
        unsafe { CStr::from_ptr(aorta_last_error()) }.to_string_lossy().into_owned()
    }

    fn state(n_joints: usize, positions: *const f64) -> CRobotState {
        CRobotState {
            stamp_ns: 1,
            seq: 1,
            n_joints,
            joint_positions: positions,
            joint_velocities: std::ptr::null(),
            joint_names: std::ptr::null(),
            position: [0.5, 0.0, 0.3],
            orientation: [1.0, 0.0, 0.0, 0.0],
            linear_velocity: [0.0; 3],
            angular_velocity: [0.0; 3],
            contact_force: [0.0; 3],
            mode: 1,
            force_cap_n: 20.0,
            fault: std::ptr::null(),
        }
    }

    #[test]
    fn open_reports_configuration_errors_naming_the_key() {
        let service = CString::new("shim-test").unwrap();
        let bad = CString::new("[zenoh]\nmood = \"client\"\n").unwrap();
        // SAFETY: valid strings.
        let s = unsafe { aorta_open(service.as_ptr(), bad.as_ptr()) };
        assert!(s.is_null());
        assert!(last_error().contains("mood"), "{}", last_error());
        // SAFETY: NULL arguments are checked.
        assert!(unsafe { aorta_open(std::ptr::null(), bad.as_ptr()) }.is_null());
        assert_eq!(last_error(), "service is NULL");
    }

    #[test]
    fn null_session_and_state_are_errors_not_crashes() {
        let st = state(0, std::ptr::null());
        // SAFETY: NULL session is checked.
        assert_eq!(unsafe { aorta_publish_robot_state(std::ptr::null_mut(), &st) }, -1);
        assert_eq!(last_error(), "session is NULL");
        // SAFETY: as above.
        assert_eq!(unsafe { aorta_rejected_count(std::ptr::null()) }, -1);
        // SAFETY: closing NULL is a no-op.
        unsafe { aorta_close(std::ptr::null_mut()) };
        assert_eq!(last_error(), "");
    }

    #[test]
    fn c_states_become_valid_wire_messages_or_clear_errors() {
        use aorta_proto::Validate;
        let q = [0.1; 7];
        // SAFETY: q outlives the call and holds 7 values.
        let m = unsafe { robot_state(&state(7, q.as_ptr())) }.unwrap();
        m.validate().unwrap();
        assert_eq!(m.joint_names[6], "joint_7");
        assert_eq!(m.driver, "shim");
        // SAFETY: the NULL pointer is checked before use.
        let e = unsafe { robot_state(&state(7, std::ptr::null())) }.unwrap_err();
        assert!(e.contains("joint_positions is NULL"), "{e}");
        // SAFETY: rejected before the pointer is read.
        let e = unsafe { robot_state(&state(33, q.as_ptr())) }.unwrap_err();
        assert!(e.contains("n_joints = 33"), "{e}");
        let mut nan = state(7, q.as_ptr());
        nan.position[0] = f64::NAN;
        // SAFETY: as above.
        let m = unsafe { robot_state(&nan) }.unwrap();
        assert!(m.validate().is_err(), "NaN is caught by the wire validation before publishing");
    }
}
