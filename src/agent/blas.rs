//! The three matrix products of an MLP's update, as direct calls to the
//! `sgemm_` inside libtorch (Intel MKL in PyTorch's x86 wheels), with the
//! arguments libtorch's own `addmm`/`mm` pick for row-major operands
//! (`aten/src/ATen/native/LinearAlgebra.cpp`, `addmm_impl_cpu_`, and
//! `cpublas::gemm`); and the one-observation layer of acting, a call to
//! its `sgemv_` with the arguments `addmv` picks (`addmv_impl_cpu`).
//! libtorch's wrapping of each product (operand checks, the output's
//! allocation, the dispatch) costs more than the product at a 16-64-16
//! net's shapes (`cargo bench --bench hot_path`).
//!
//! The symbols are resolved in libtorch's own library (`dlopen` of the
//! already loaded `libtorch_cpu.so`, then `dlsym` on that handle), never
//! process-wide: a process that also loads another BLAS (an ILP64 one, say,
//! whose `sgemm_` takes 64-bit sizes) cannot hand us that one. libtorch
//! itself calls these with 32-bit sizes, which is what `Sgemm` and
//! `Sgemv` declare; four small products are still checked against libtorch's
//! (to float tolerance) before the path is trusted. Where there is no such
//! library or symbol (macOS, whose libtorch is a `.dylib`; an aarch64 or
//! other wheel built without a Fortran BLAS interface), [`Blas::find`] is
//! `None` and the agent takes the autograd path, saying so in the run's
//! first line.
//!
//! Results agree with libtorch's to float tolerance, not to the bit: MKL
//! picks its kernels by CPU, thread count and the operands' alignment.
//!
//! Beside the calls, the buffers they read and write: a tensor's values as
//! a slice (`f32s`, `values`), their place kept for acting (`Pinned`), and
//! 64-byte aligned scratch (`Aligned`).

use std::ffi::{c_char, c_int};
use std::sync::OnceLock;

use tch::{Kind, Tensor};

/// Fortran BLAS `sgemm`: C ← α op(A) op(B) + β C, column-major, 32-bit ints
/// (MKL's LP64 interface, which libtorch calls).
type Sgemm = unsafe extern "C" fn(
    transa: *const c_char,
    transb: *const c_char,
    m: *const c_int,
    n: *const c_int,
    k: *const c_int,
    alpha: *const f32,
    a: *const f32,
    lda: *const c_int,
    b: *const f32,
    ldb: *const c_int,
    beta: *const f32,
    c: *mut f32,
    ldc: *const c_int,
) -> ();

/// Fortran BLAS `sgemv`: y ← α op(A) x + β y, column-major, 32-bit ints.
type Sgemv = unsafe extern "C" fn(
    trans: *const c_char,
    m: *const c_int,
    n: *const c_int,
    alpha: *const f32,
    a: *const f32,
    lda: *const c_int,
    x: *const f32,
    incx: *const c_int,
    beta: *const f32,
    y: *mut f32,
    incy: *const c_int,
) -> ();

/// The BLAS libtorch carries.
#[derive(Clone, Copy)]
pub struct Blas {
    sgemm: Sgemm,
    sgemv: Sgemv,
}

impl Blas {
    /// libtorch's own `sgemm_`, when its library exports one that
    /// computes what libtorch's products do.
    pub fn find() -> Option<Blas> {
        static FOUND: OnceLock<Option<Blas>> = OnceLock::new();
        *FOUND.get_or_init(|| {
            // libtorch is loaded by now (tch links it); make sure of it.
            let _ = tch::get_num_threads();
            // SAFETY: dlopen with RTLD_NOLOAD only returns a handle to a
            // library already in the process (it loads nothing); dlsym on
            // that handle searches that library and its dependencies.
            let (gemm, gemv) = unsafe {
                let handle = libc::dlopen(c"libtorch_cpu.so".as_ptr(), libc::RTLD_NOLOAD | libc::RTLD_LAZY);
                if handle.is_null() {
                    return None;
                }
                let symbols = (
                    libc::dlsym(handle, c"sgemm_".as_ptr()),
                    libc::dlsym(handle, c"sgemv_".as_ptr()),
                );
                libc::dlclose(handle);
                symbols
            };
            if gemm.is_null() || gemv.is_null() {
                return None;
            }
            // SAFETY: as above; each symbol is the Fortran routine of its name.
            let blas = unsafe {
                Blas {
                    sgemm: std::mem::transmute::<*mut libc::c_void, Sgemm>(gemm),
                    sgemv: std::mem::transmute::<*mut libc::c_void, Sgemv>(gemv),
                }
            };
            agrees_with_libtorch(&blas).then_some(blas)
        })
    }

    /// Column-major `sgemm` with every size checked against the slices.
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        &self,
        (transa, transb): (u8, u8),
        (m, n, k): (usize, usize, usize),
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        beta: f32,
        c: &mut [f32],
        ldc: usize,
    ) {
        // The extent of an ld-strided column-major matrix of rows × cols.
        let extent = |rows: usize, cols: usize, ld: usize| if cols == 0 { 0 } else { (cols - 1) * ld + rows };
        let (a_rows, a_cols) = if transa == b'N' { (m, k) } else { (k, m) };
        let (b_rows, b_cols) = if transb == b'N' { (k, n) } else { (n, k) };
        assert!(lda >= a_rows.max(1) && ldb >= b_rows.max(1) && ldc >= m.max(1));
        assert!(a.len() >= extent(a_rows, a_cols, lda), "A is too short");
        assert!(b.len() >= extent(b_rows, b_cols, ldb), "B is too short");
        assert!(c.len() >= extent(m, n, ldc), "C is too short");
        let int = |v: usize| c_int::try_from(v).expect("a BLAS size fits in 32 bits");
        let (m, n, k, lda, ldb, ldc) = (int(m), int(n), int(k), int(lda), int(ldb), int(ldc));
        let (transa, transb) = (transa as c_char, transb as c_char);
        let alpha = 1.0f32;
        // SAFETY: every matrix lies inside its slice (checked above), C is
        // borrowed mutably and so overlaps neither A nor B.
        unsafe {
            (self.sgemm)(
                &transa,
                &transb,
                &m,
                &n,
                &k,
                &alpha,
                a.as_ptr(),
                &lda,
                b.as_ptr(),
                &ldb,
                &beta,
                c.as_mut_ptr(),
                &ldc,
            )
        };
    }

    /// z ← x Wᵀ + b for `rows` rows: x `[rows, fan_in]`, W `[fan_out, fan_in]`,
    /// b `[fan_out]`, z `[rows, fan_out]`, all row-major (`torch.nn.functional.linear`,
    /// which is `addmm(b, x, Wᵀ)`: the bias copied into z, then added to).
    pub fn linear(&self, x: &[f32], w: &[f32], bias: &[f32], z: &mut [f32], rows: usize) {
        let fan_out = bias.len();
        let fan_in = w.len() / fan_out.max(1);
        assert_eq!(w.len(), fan_in * fan_out);
        for row in z[..rows * fan_out].chunks_exact_mut(fan_out) {
            row.copy_from_slice(bias);
        }
        self.gemm(
            (b'T', b'N'),
            (fan_out, rows, fan_in),
            w,
            fan_in,
            x,
            fan_in,
            1.0,
            z,
            fan_out,
        );
    }

    /// z ← b + W x for one row: x `[fan_in]`, W `[fan_out, fan_in]`
    /// row-major, b and z `[fan_out]` (`b.addmv(W, x)`, how a one-observation
    /// forward steps through a layer: the bias copied into z, then W x added
    /// by `sgemv` on Wᵀ's column-major view).
    pub fn linear_one(&self, x: &[f32], w: &[f32], bias: &[f32], z: &mut [f32]) {
        let (fan_in, fan_out) = (x.len(), bias.len());
        assert!(
            w.len() == fan_in * fan_out && z.len() == fan_out,
            "shapes of a one-row layer"
        );
        z.copy_from_slice(bias);
        let int = |v: usize| c_int::try_from(v).expect("a BLAS size fits in 32 bits");
        let (m, n, lda, one) = (int(fan_in), int(fan_out), int(fan_in.max(1)), 1 as c_int);
        let (trans, alpha, beta) = (b'T' as c_char, 1.0f32, 1.0f32);
        // SAFETY: W is fan_out columns of fan_in (its slice's length, checked
        // above), x and z hold m and n values, z borrowed mutably.
        unsafe {
            (self.sgemv)(
                &trans,
                &m,
                &n,
                &alpha,
                w.as_ptr(),
                &lda,
                x.as_ptr(),
                &one,
                &beta,
                z.as_mut_ptr(),
                &one,
            )
        };
    }

    /// dW ← dzᵀ h: dz `[rows, fan_out]`, h `[rows, fan_in]`, dW `[fan_out, fan_in]`
    /// (`dz.t().mm(h)`).
    pub fn weight_gradient(&self, dz: &[f32], h: &[f32], dw: &mut [f32], rows: usize) {
        let fan_out = dz.len() / rows.max(1);
        let fan_in = h.len() / rows.max(1);
        assert_eq!(dw.len(), fan_out * fan_in);
        self.gemm(
            (b'N', b'T'),
            (fan_in, fan_out, rows),
            h,
            fan_in,
            dz,
            fan_out,
            0.0,
            dw,
            fan_in,
        );
    }

    /// dh ← dz W: dz `[rows, fan_out]`, W `[fan_out, fan_in]`, dh `[rows, fan_in]`
    /// (`dz.mm(W)`).
    pub fn input_gradient(&self, dz: &[f32], w: &[f32], dh: &mut [f32], rows: usize) {
        let fan_out = dz.len() / rows.max(1);
        let fan_in = w.len() / fan_out.max(1);
        assert_eq!(w.len(), fan_out * fan_in);
        self.gemm(
            (b'N', b'N'),
            (fan_in, rows, fan_out),
            w,
            fan_in,
            dz,
            fan_out,
            0.0,
            dh,
            fan_in,
        );
    }
}

/// Whether `a` and `b` hold the same values to 1e-5 relative (and 1e-6 absolute).
pub fn close(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-6 + 1e-5 * y.abs())
}

/// True when `blas`'s four products equal libtorch's `linear`,
/// `dz.t().mm(h)`, `dz.mm(W)` and `addmv` to float tolerance on a small case.
fn agrees_with_libtorch(blas: &Blas) -> bool {
    let (rows, fan_in, fan_out) = (5usize, 3usize, 4usize);
    let values =
        |n: usize, k: usize| -> Vec<f32> { (0..n).map(|i| ((i * 37 + k) % 23) as f32 / 7.0 - 1.5).collect() };
    let (x, w, bias, dz) = (
        values(rows * fan_in, 1),
        values(fan_out * fan_in, 2),
        values(fan_out, 3),
        values(rows * fan_out, 4),
    );
    let tensor = |v: &[f32], r: usize, c: usize| Tensor::from_slice(v).view([r as i64, c as i64]);
    let (xt, wt, dzt) = (
        tensor(&x, rows, fan_in),
        tensor(&w, fan_out, fan_in),
        tensor(&dz, rows, fan_out),
    );
    let host = |t: Tensor| Vec::<f32>::try_from(&t.contiguous().view(-1)).ok();
    let mut z = Aligned::zeros(rows * fan_out);
    blas.linear(&x, &w, &bias, z.as_mut_slice(), rows);
    let mut dw = Aligned::zeros(fan_out * fan_in);
    blas.weight_gradient(&dz, &x, dw.as_mut_slice(), rows);
    let mut dh = Aligned::zeros(rows * fan_in);
    blas.input_gradient(&dz, &w, dh.as_mut_slice(), rows);
    let mut one = Aligned::zeros(fan_out);
    blas.linear_one(&x[..fan_in], &w, &bias, one.as_mut_slice());
    let agrees = |t: Tensor, ours: &Aligned| host(t).is_some_and(|v| close(ours.as_slice(), &v));
    let bias_t = Tensor::from_slice(&bias);
    agrees(xt.linear(&wt, Some(&bias_t)), &z)
        && agrees(dzt.tr().mm(&xt), &dw)
        && agrees(dzt.mm(&wt), &dh)
        && agrees(bias_t.addmv(&wt, &xt.get(0)), &one)
}

// A CPU tensor's values in place, as the direct paths hand them to the
// products (`agent::direct`, `agent::conv`, `agent::norm_mlp`): no copy,
// no libtorch call.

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

/// f32 values starting on a 64-byte boundary, as libtorch's CPU allocator
/// places a tensor's (MKL's fastest kernels want it). With
/// `TRAINER_MISALIGN=1` every buffer starts 4 bytes past the boundary
/// instead, so that a test which holds only for one of MKL's kernel
/// choices fails where it can be seen (`scripts/test` runs the lib tests
/// so once).
pub struct Aligned {
    store: Vec<f32>,
    start: usize,
    len: usize,
}

impl Aligned {
    /// `len` zeros.
    pub fn zeros(len: usize) -> Self {
        static SHIFT: OnceLock<usize> = OnceLock::new();
        let shift = *SHIFT
            .get_or_init(|| usize::from(std::env::var_os("TRAINER_MISALIGN").is_some_and(|v| v == "1")));
        let store = vec![0f32; len + 17];
        let start = store.as_ptr().align_offset(64).min(16) + shift;
        Self { store, start, len }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn as_slice(&self) -> &[f32] {
        &self.store[self.start..self.start + self.len]
    }

    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.store[self.start..self.start + self.len]
    }
}

/// A contiguous CPU f32 tensor's values, their place asked of libtorch
/// once. Acting reads every layer each env step, and each question put to
/// a tensor (its device, kind, layout, length, data pointer) is a call
/// into libtorch that costs about as much as a small layer's arithmetic.
/// The parameters are written in place (the optimiser's step, a target
/// copy, a checkpoint's load), never moved, so the place stays theirs;
/// `keep`, a second handle on the storage, keeps the values alive should
/// a parameter ever be re-seated, and the update checks that none was
/// (`agent::direct`'s `DirectUpdate::gradient`).
pub struct Pinned {
    keep: Tensor,
    ptr: *const f32,
    len: usize,
}

// SAFETY: `ptr` points into `keep`'s storage, which this value owns a
// handle on; a `Tensor` may move between threads, and so may this.
unsafe impl Send for Pinned {}

impl Pinned {
    pub fn of(t: &Tensor) -> Option<Self> {
        let values = f32s(t)?;
        Some(Self {
            keep: t.alias(),
            ptr: values.as_ptr(),
            len: values.len(),
        })
    }

    #[inline]
    pub fn values(&self) -> &[f32] {
        // SAFETY: `keep` holds the storage `ptr` points into, with `len`
        // f32s (checked by `f32s` when pinned); nothing resizes it.
        unsafe { std::slice::from_raw_parts(self.ptr, self.len) }
    }

    /// Whether `t` still keeps its values where they were pinned.
    pub fn still_at(&self, t: &[f32]) -> bool {
        std::ptr::eq(t.as_ptr(), self.ptr) && t.len() == self.len && self.keep.defined()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::InitRng;

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(&t.contiguous().view(-1)).expect("CPU f32")
    }

    fn aligned(v: &[f32]) -> Aligned {
        let mut a = Aligned::zeros(v.len());
        a.as_mut_slice().copy_from_slice(v);
        a
    }

    /// Each product equals libtorch's to 1e-5 relative at the update's
    /// shapes (the 4-input first layer, the 2-action last, 64 and 128 rows),
    /// and the one-row layer equals `addmv` at each layer's shape.
    #[test]
    fn the_products_are_libtorchs() {
        let Some(blas) = Blas::find() else {
            eprintln!("this libtorch has no sgemm_: nothing to compare");
            return;
        };
        tch::set_num_threads(1);
        let mut rng = InitRng::new(5);
        let mut draw = |shape: &[i64]| rng.uniform_tensor(shape, 1.0, tch::Device::Cpu).expect("draw");
        for (fan_in, fan_out, rows) in [
            (4, 256, 128),
            (256, 256, 64),
            (256, 2, 128),
            (16, 64, 64),
            (64, 16, 7),
            (4, 16, 1),
        ] {
            let (x, w, b, dz) = (
                draw(&[rows, fan_in]),
                draw(&[fan_out, fan_in]),
                draw(&[fan_out]),
                draw(&[rows, fan_out]),
            );
            let r = rows as usize;
            let mut z = Aligned::zeros(r * fan_out as usize);
            blas.linear(
                aligned(&values(&x)).as_slice(),
                aligned(&values(&w)).as_slice(),
                &values(&b),
                z.as_mut_slice(),
                r,
            );
            assert!(
                close(z.as_slice(), &values(&x.linear(&w, Some(&b)))),
                "linear {fan_in}→{fan_out}, {rows} rows"
            );
            let mut dw = Aligned::zeros((fan_in * fan_out) as usize);
            blas.weight_gradient(
                aligned(&values(&dz)).as_slice(),
                aligned(&values(&x)).as_slice(),
                dw.as_mut_slice(),
                r,
            );
            assert!(
                close(dw.as_slice(), &values(&dz.tr().mm(&x))),
                "dW {fan_in}→{fan_out}, {rows} rows"
            );
            let mut dh = Aligned::zeros(r * fan_in as usize);
            blas.input_gradient(
                aligned(&values(&dz)).as_slice(),
                aligned(&values(&w)).as_slice(),
                dh.as_mut_slice(),
                r,
            );
            assert!(
                close(dh.as_slice(), &values(&dz.mm(&w))),
                "dh {fan_in}→{fan_out}, {rows} rows"
            );
            let mut one = Aligned::zeros(fan_out as usize);
            let x0 = x.get(0);
            blas.linear_one(
                aligned(&values(&x0)).as_slice(),
                aligned(&values(&w)).as_slice(),
                &values(&b),
                one.as_mut_slice(),
            );
            assert!(
                close(one.as_slice(), &values(&b.addmv(&w, &x0))),
                "one row {fan_in}→{fan_out}"
            );
        }
    }

    #[test]
    fn aligned_buffers_start_on_64_bytes_unless_misaligned_on_purpose() {
        let misaligned = std::env::var_os("TRAINER_MISALIGN").is_some_and(|v| v == "1");
        for n in [0, 1, 17, 1000] {
            let a = Aligned::zeros(n);
            assert_eq!(a.len(), n);
            let offset = a.as_slice().as_ptr() as usize % 64;
            assert_eq!(offset, if misaligned { 4 } else { 0 });
        }
    }

    #[test]
    fn the_blas_is_found_in_libtorchs_own_library() {
        // PyTorch's x86-64 Linux wheels carry MKL inside libtorch_cpu.so.
        if cfg!(all(target_os = "linux", target_arch = "x86_64")) {
            assert!(Blas::find().is_some(), "libtorch_cpu.so exports sgemm_");
        }
    }
}
