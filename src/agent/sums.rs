//! Column sums of a row-major matrix in the order libtorch's `sum(0)`
//! adds, so a bias gradient summed here has the bits libtorch's has.
//!
//! libtorch sums a float column in one of two orders
//! (`aten/src/ATen/native/cpu/SumKernel.cpp`): a cascade (runs of 16
//! rows summed in turn, the run totals summed at the next level), or
//! four interleaved cascades (rows 0, 4, 8, … and 1, 5, 9, …, the rows
//! left over added to the first, then the four added in turn). Which
//! columns get which depends on the width of the CPU's vectors libtorch
//! dispatched to (8 floats for AVX2, 16 for AVX-512): [`lanes`] finds it
//! once by comparing with libtorch on a probe.

use std::sync::OnceLock;

use tch::{Kind, Tensor};

/// Levels of running totals.
const LEVELS: usize = 4;

/// log2 of the rows summed in turn before their total moves up a level:
/// 4 (runs of 16) up to 2^19 rows, longer beyond (libtorch's
/// `max(4, CeilLog2(n) / 4)`).
fn run_power(n: usize) -> u32 {
    let ceil_log2 = if n <= 1 {
        0
    } else {
        usize::BITS - (n - 1).leading_zeros()
    };
    (ceil_log2 / LEVELS as u32).max(4)
}

/// Σ over `n` rows of `row(i)` (each `cols` wide) into `out`, as
/// libtorch's `multi_row_sum`: runs of 16 rows (more for very long
/// columns) into level 0, each level's total moved up while the row count
/// is a multiple of the run there.
fn cascade<'a>(out: &mut [f32], n: usize, row: impl Fn(usize) -> &'a [f32]) {
    let cols = out.len();
    if cols == 0 {
        return;
    }
    let power = run_power(n);
    let run = 1usize << power;
    let mut acc = vec![0f32; LEVELS * cols];
    let mut i = 0;
    while i + run <= n {
        for _ in 0..run {
            for (a, v) in acc[..cols].iter_mut().zip(row(i)) {
                *a += v;
            }
            i += 1;
        }
        for level in 1..LEVELS {
            let (below, here) = acc.split_at_mut(level * cols);
            let below = &mut below[(level - 1) * cols..];
            for (a, b) in here[..cols].iter_mut().zip(below.iter_mut()) {
                *a += *b;
                *b = 0.0;
            }
            let mask = (run - 1) << (level * power as usize);
            if i & mask != 0 {
                break;
            }
        }
    }
    for r in i..n {
        for (a, v) in acc[..cols].iter_mut().zip(row(r)) {
            *a += v;
        }
    }
    let (first, rest) = acc.split_at_mut(cols);
    for level in rest.chunks_exact(cols) {
        for (a, v) in first.iter_mut().zip(level) {
            *a += v;
        }
    }
    out.copy_from_slice(first);
}

/// Σ over rows as libtorch's `row_sum`: four interleaved cascades, the
/// leftover rows into the first, then the four added in turn.
fn interleaved<'a>(out: &mut [f32], n: usize, row: impl Fn(usize) -> &'a [f32] + Copy) {
    let cols = out.len();
    if cols == 0 {
        return;
    }
    let quarter = n / 4;
    let mut partial = vec![0f32; 4 * cols];
    for (k, p) in partial.chunks_exact_mut(cols).enumerate() {
        cascade(p, quarter, |i| row(4 * i + k));
    }
    let (first, rest) = partial.split_at_mut(cols);
    for r in 4 * quarter..n {
        for (a, v) in first.iter_mut().zip(row(r)) {
            *a += v;
        }
    }
    for p in rest.chunks_exact(cols) {
        for (a, v) in first.iter_mut().zip(p) {
            *a += v;
        }
    }
    out.copy_from_slice(first);
}

/// The column sums of `m` (`rows` × `out.len()`, row-major, at least 2
/// columns) into `out`, in libtorch's order on a CPU whose vectors hold
/// `lanes` floats.
pub fn column_sums(m: &[f32], rows: usize, out: &mut [f32], lanes: usize) {
    let cols = out.len();
    assert_eq!(m.len(), rows * cols);
    // Blocks of 4 vectors (4 columns where the matrix is narrower than
    // one vector) are cascades; the columns after them are interleaved.
    let block = if cols >= lanes { 4 * lanes } else { 4 };
    let split = cols / block * block;
    let (cascaded, rest) = out.split_at_mut(split);
    cascade(cascaded, rows, |i| &m[i * cols..i * cols + split]);
    interleaved(rest, rows, |i| &m[i * cols + split..(i + 1) * cols]);
    // libtorch adds each sum to its zeroed output: −0 comes out +0.
    for v in out {
        *v += 0.0;
    }
}

/// The vector width (in floats) whose order matches libtorch's `sum(0)`
/// here, found once on a probe matrix; `None` when neither 8 nor 16 does
/// (a libtorch that sums another way).
pub fn lanes() -> Option<usize> {
    static FOUND: OnceLock<Option<usize>> = OnceLock::new();
    *FOUND.get_or_init(|| {
        // 70 × 40: a cascade for 32 columns and interleaved sums for 8
        // with 8-float vectors, interleaved for all 40 with 16; values
        // whose sums round differently in each order.
        let (rows, cols) = (70usize, 40usize);
        let m: Vec<f32> = (0..rows * cols)
            .map(|i| ((i * 7_919) % 1_009) as f32 / 97.0 - 5.0 + (i % 3) as f32 * 1e-3)
            .collect();
        let theirs = Tensor::from_slice(&m)
            .view([rows as i64, cols as i64])
            .sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
        let theirs = super::rows::host_f32(&theirs)?;
        [8, 16].into_iter().find(|&lanes| {
            let mut ours = vec![0f32; cols];
            column_sums(&m, rows, &mut ours, lanes);
            ours == theirs
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::InitRng;

    /// The bias gradients' sums equal libtorch's bit for bit at the
    /// widths and batch sizes the updates use and at odd ones (on one
    /// thread, as `agent::direct` sums them; see its note on threads).
    #[test]
    fn same_bits_as_libtorchs_sum() {
        tch::set_num_threads(1);
        let lanes = lanes().expect("libtorch's sum order is one of the two known");
        assert_eq!(
            (run_power(64), run_power(1 << 16), run_power((1 << 20) + 1)),
            (4, 4, 5)
        );
        let mut rng = InitRng::new(8);
        for rows in [1usize, 3, 16, 17, 32, 64, 100, 256, 300] {
            // (One column is summed another way, as a contiguous run:
            // `agent::direct` takes no layer that narrow.)
            for cols in [2usize, 3, 4, 5, 8, 16, 24, 32, 40, 64, 100, 256] {
                let t = rng
                    .uniform_tensor(&[rows as i64, cols as i64], 3.0, tch::Device::Cpu)
                    .expect("draw");
                let m = super::super::rows::host_f32(&t).expect("f32");
                let theirs = t.sum_dim_intlist([0i64].as_slice(), false, Kind::Float);
                let mut ours = vec![0f32; cols];
                column_sums(&m, rows, &mut ours, lanes);
                assert_eq!(
                    ours,
                    super::super::rows::host_f32(&theirs).expect("f32"),
                    "{rows} × {cols}"
                );
            }
        }
    }
}
