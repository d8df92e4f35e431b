//! The booth protocol (thesis 4.2.1): which poses the patient takes, in which order, and when a
//! pose is good enough to capture. Pure logic, no UI and no I/O besides reading protocol files:
//! the capture screen feeds it the vision pipeline's gate metrics and stores what it asks for.

pub mod gates;
pub mod session;
pub mod spec;

pub use gates::{GateReport, Observations, StreamMetrics};
pub use session::{Action, Phase, Session, SessionError, StepOutcome, Update};
pub use spec::{Gate, Protocol, ProtocolError, StepKind, StepSpec, StreamRole};
