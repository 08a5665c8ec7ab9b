//! A CPU tensor's values in place, as the direct update paths read and
//! write them (`agent::direct`, `agent::conv`, `agent::norm_mlp`): no copy,
//! no libtorch call.

use tch::{Kind, Tensor};

/// Inputs as the conv layer takes them: f32s (an env's observations), or
/// the bytes the frame replay stores (`replay::frames`).
#[derive(Debug, Clone, Copy)]
pub enum Values<'a> {
    F32(&'a [f32]),
    U8(&'a [u8]),
}

impl Values<'_> {
    pub fn len(&self) -> usize {
        match self {
            Values::F32(v) => v.len(),
            Values::U8(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The values of a contiguous CPU f32 tensor, in place.
pub fn f32s(t: &Tensor) -> Option<&[f32]> {
    if t.device() != tch::Device::Cpu || t.kind() != Kind::Float || !t.is_contiguous() {
        return None;
    }
    let n = t.numel();
    if n == 0 {
        return Some(&[]);
    }
    // SAFETY: a contiguous CPU f32 tensor holds `n` f32 at its data
    // pointer, alive while `t` is borrowed.
    Some(unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, n) })
}

/// The values of a contiguous CPU f32 or u8 tensor, in place.
pub fn values(t: &Tensor) -> Option<Values<'_>> {
    if t.device() != tch::Device::Cpu || !t.is_contiguous() {
        return None;
    }
    match t.kind() {
        Kind::Float => f32s(t).map(Values::F32),
        Kind::Uint8 => {
            let n = t.numel();
            // SAFETY: a contiguous CPU u8 tensor holds `n` bytes at its data
            // pointer, alive while `t` is borrowed.
            Some(Values::U8(match n {
                0 => &[],
                _ => unsafe { std::slice::from_raw_parts(t.data_ptr() as *const u8, n) },
            }))
        }
        _ => None,
    }
}

/// As [`f32s`], to write into.
///
/// # Safety
/// No other reference to the tensor's memory may be alive while the slice
/// is. Here: the online net's gradient views, disjoint slices of the
/// optimiser's own gradient buffer, which nothing else reads or writes
/// during an update.
#[allow(clippy::mut_from_ref)]
pub unsafe fn f32s_mut(t: &Tensor) -> Option<&mut [f32]> {
    if t.device() != tch::Device::Cpu || t.kind() != Kind::Float || !t.is_contiguous() {
        return None;
    }
    let n = t.numel();
    if n == 0 {
        return Some(&mut []);
    }
    // SAFETY: as in `f32s`, with the caller's promise above.
    Some(unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) })
}
