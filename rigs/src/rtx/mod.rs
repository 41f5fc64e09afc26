//! The real UMI RTX arm over its serial line (shared/RTX.md).
//!
//! - [`codec`]: every command and reply as bytes, no I/O.
//! - [`emulator`]: the two intelligent peripherals as a state machine; [`pty`]
//!   serves it on a pseudo-terminal.
//! - [`transport`] and [`driver`]: the host side over the `serialport` crate;
//!   [`homing`]: end-stop homing by the host.
//! - [`rig`]: [`RtxRig`], the arm as a [`crate::Rig`]; [`camera`]: its image sources.
//! - [`emulated`]: [`EmulatedRtx`], the simulator's scene driven through an
//!   [`RtxRig`] on an emulator's pty (the serial path, end to end, in CI).

pub mod camera;
pub mod codec;
pub mod driver;
pub mod emulated;
pub mod emulator;
pub mod homing;
pub mod pty;
pub mod rig;
pub mod transport;

pub use camera::{CameraSource, ImageSequence, MAX_FRAME_PIXELS, RawPipe, frame_too_large};
pub use driver::{DriverConfig, DriverError, JointTarget, RtxDriver};
pub use emulated::EmulatedRtx;
pub use emulator::{BYTE_TIME_9600, Emulator, EmulatorConfig, FaultRates, Faults, PowerOn};
pub use homing::{HOMED_MARK, HomingPlan, SeekReport, StopCounts, StopSeek};
pub use pty::{EmulatorHandle, PtyError, serve_forever};
pub use rig::{GripperConfig, Homing, RtxRig, RtxRigConfig};
pub use transport::{LinkError, LinkTiming, Transport};
