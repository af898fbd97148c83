//! Zero-copy IPC over iceoryx2: a LiDAR process publishes sweeps into shared memory, the
//! odometry process (`houghlo track`) runs [`crate::odometry::Odometry::push`] on each
//! sample where it lies and publishes one pose per sweep.
//!
//! Services, all under one prefix (`ipc.prefix`, default `houghlo/v3`: the wire version,
//! see [`messages`]), so instances with different prefixes never see each other:
//! - `<prefix>/sweeps`: publish-subscribe, payload `[[f32; 4]]` (up to
//!   `capacity.max_points` points and a block of their per-point times, 4 per element),
//!   user header [`messages::SweepHeader`]; safe overflow (the newest sweep wins, the
//!   publisher never blocks);
//! - `<prefix>/sweeps/event`: event, notified after each sweep (the tracker's wake-up);
//! - `<prefix>/poses`: publish-subscribe of [`messages::PoseMsg`];
//! - `<prefix>/poses/event`: event, notified after each pose;
//! - `<prefix>/poses/latest`: blackboard holding the newest pose, when `ipc.pose_output` is
//!   `"latest"` or `"both"` (allocation-free; see [`board`]).
//!
//! Modules: [`messages`] (wire types, validation), [`channel`] (QoS, ports), [`board`]
//! (the newest-pose blackboard, and [`board::PoseSource`] for readers), [`lidar`]
//! (the publishing side: pacing, filling samples), [`tracker`] (the odometry service loop).

pub mod board;
pub mod channel;
pub mod lidar;
pub mod messages;
pub mod tracker;

pub use channel::{Endpoints, ServiceNames};
pub use messages::{PoseMsg, Reject, SweepHeader, validate_sweep};

/// Converts any iceoryx2 error into [`crate::Error::Ipc`] with what was being done.
pub(crate) fn ipc_err(what: impl std::fmt::Display, e: impl std::fmt::Debug) -> crate::Error {
    crate::Error::Ipc(format!("{what}: {e:?}"))
}

/// Runs `waitset` until its callback stops it or a stop is requested: every wait is bounded
/// by [`crate::shutdown::POLL`] and the request checked after it. iceoryx2's own
/// termination signal ends it too (it is then recorded as a request); an interrupted wait
/// (any signal caught on this thread, SIGCONT included) only goes round again.
pub fn wait_until_stopped(
    waitset: &iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>,
    on_wake: &mut dyn FnMut(
        iceoryx2::waitset::WaitSetAttachmentId<iceoryx2::prelude::ipc::Service>,
    ) -> iceoryx2::prelude::CallbackProgression,
) -> crate::Result<()> {
    use iceoryx2::waitset::WaitSetRunResult;
    while !crate::shutdown::requested() {
        match waitset.wait_and_process_once_with_timeout(&mut *on_wake, crate::shutdown::POLL) {
            Ok(WaitSetRunResult::StopRequest) => break,
            Ok(WaitSetRunResult::TerminationRequest) => crate::shutdown::request(),
            Ok(_) => {}
            Err(e) => return Err(ipc_err("waitset", e)),
        }
    }
    Ok(())
}
