//! Loans of plain wire types without a default written first.
//!
//! `Publisher::loan` builds `T::default()` and copies it into the loaned
//! chunk: for the plant's 48 KiB [`WorldState`] and 8 KiB [`PlantStatus`]
//! that was a 56 KiB build and copy every tick (~14 % of the plant's CPU
//! per lockstep tick at three agents, `perf`), though the plant then
//! writes only a header and a few robots. [`loan`] hands out the chunk as
//! it lies in shared memory, for the publisher to overwrite what it sends.

use iceoryx2::port::LoanError;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::sample_mut::SampleMut;
use protocol::wire::{PlantStatus, WorldState};

use crate::services::Ipc;

/// A wire type every bit pattern of which is a value of it.
///
/// # Safety
/// Implement only for `#[repr(C)]` types made of integers, floats and
/// arrays or structs of them (no `bool`, `char`, enum, reference or
/// pointer): then any bytes are a value.
pub unsafe trait Plain: ZeroCopySend + core::fmt::Debug + Sized {}

// SAFETY: Header, integers, f64 and arrays of RobotState (six f64).
unsafe impl Plain for WorldState {}
// SAFETY: Header, integers and an array of u64.
unsafe impl Plain for PlantStatus {}

/// Loan a sample of `T` holding whatever its chunk held (zeros, or an
/// earlier sample of this service): the caller overwrites every field a
/// reader looks at — for the types here the header, the counters and the
/// first `len` entries; readers never look past `len`.
pub fn loan<T: Plain>(
    publisher: &Publisher<Ipc, T, ()>,
) -> Result<SampleMut<Ipc, T, ()>, LoanError> {
    let sample = publisher.loan_uninit()?;
    // SAFETY: the chunk lies in iceoryx2's data segment, shared memory the
    // OS zero-filled when it was created and written since only with
    // samples of this service: initialised bytes, never memory Rust left
    // uninitialised; and any bytes are a `T` (`Plain`).
    Ok(unsafe { sample.assume_init() })
}
