//! Strided f32 GEMM: `dst = alpha*dst + beta*a@b` over bounds-checked matrix views, on the
//! `gemm` crate (its AVX-512 micro-kernels, 2-3x candle's default AVX2 ones on this CPU).
//! Views carry row and column strides, so `x @ w^T`, column blocks of a fused QKV buffer
//! and transposed operands cost no copy.

/// A read-only matrix view: element (i, j) is `data[i*rs + j*cs]`.
#[derive(Clone, Copy, Debug)]
pub struct Mat<'a> {
    pub(crate) data: &'a [f32],
    rows: usize,
    cols: usize,
    pub(crate) rs: usize,
    pub(crate) cs: usize,
}

/// A writable matrix view, same addressing as [`Mat`].
#[derive(Debug)]
pub struct MatMut<'a> {
    pub(crate) data: &'a mut [f32],
    rows: usize,
    cols: usize,
    pub(crate) rs: usize,
    pub(crate) cs: usize,
}

fn check(len: usize, rows: usize, cols: usize, rs: usize, cs: usize) {
    if rows > 0 && cols > 0 {
        let last = (rows - 1) * rs + (cols - 1) * cs;
        assert!(last < len, "matrix view {rows}x{cols} (strides {rs}, {cs}) past a buffer of {len}");
    }
}

impl<'a> Mat<'a> {
    /// A row-major `rows x cols` matrix filling `data`.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "a {rows}x{cols} matrix needs {} values", rows * cols);
        Self { data, rows, cols, rs: cols, cs: 1 }
    }

    /// A view with explicit strides; panics if it reaches past `data`.
    pub fn strided(data: &'a [f32], rows: usize, cols: usize, rs: usize, cs: usize) -> Self {
        check(data.len(), rows, cols, rs, cs);
        Self { data, rows, cols, rs, cs }
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, ..self }
    }

    /// Rows `r0..r0+rows`, columns `c0..c0+cols`.
    pub fn block(self, r0: usize, rows: usize, c0: usize, cols: usize) -> Self {
        assert!(r0 + rows <= self.rows && c0 + cols <= self.cols, "block past the matrix");
        let off = if rows == 0 || cols == 0 { 0 } else { r0 * self.rs + c0 * self.cs };
        Self { data: &self.data[off.min(self.data.len())..], rows, cols, ..self }
    }

    /// Element (i, j); panics outside the matrix.
    #[inline]
    pub fn get(&self, i: usize, j: usize) -> f32 {
        assert!(i < self.rows && j < self.cols, "({i}, {j}) outside a {}x{} matrix", self.rows, self.cols);
        self.data[i * self.rs + j * self.cs]
    }

    /// Row i as a slice when the columns are contiguous (column stride 1).
    pub fn row(&self, i: usize) -> Option<&'a [f32]> {
        (self.cs == 1 && i < self.rows).then(|| &self.data[i * self.rs..i * self.rs + self.cols])
    }

    /// Rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Columns.
    pub fn cols(&self) -> usize {
        self.cols
    }
}

impl<'a> MatMut<'a> {
    /// A row-major `rows x cols` matrix filling `data`.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "a {rows}x{cols} matrix needs {} values", rows * cols);
        Self { data, rows, cols, rs: cols, cs: 1 }
    }

    /// A view with explicit strides; panics if it reaches past `data`.
    pub fn strided(data: &'a mut [f32], rows: usize, cols: usize, rs: usize, cs: usize) -> Self {
        check(data.len(), rows, cols, rs, cs);
        Self { data, rows, cols, rs, cs }
    }

    /// Sets element (i, j); panics outside the matrix.
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, v: f32) {
        assert!(i < self.rows && j < self.cols, "({i}, {j}) outside a {}x{} matrix", self.rows, self.cols);
        self.data[i * self.rs + j * self.cs] = v;
    }

    /// Sets row i from `v` (a slice copy when the columns are contiguous).
    pub fn set_row(&mut self, i: usize, v: &[f32]) {
        assert!(i < self.rows && v.len() == self.cols, "set_row: row {i} of {} values", v.len());
        if self.cs == 1 {
            self.data[i * self.rs..i * self.rs + self.cols].copy_from_slice(v);
        } else {
            for (j, &x) in v.iter().enumerate() {
                self.data[i * self.rs + j * self.cs] = x;
            }
        }
    }

    /// Rows `r0..r0+rows`, columns `c0..c0+cols`.
    pub fn block(self, r0: usize, rows: usize, c0: usize, cols: usize) -> MatMut<'a> {
        assert!(r0 + rows <= self.rows && c0 + cols <= self.cols, "block past the matrix");
        let off = if rows == 0 || cols == 0 { 0 } else { r0 * self.rs + c0 * self.cs };
        let len = self.data.len();
        MatMut { data: &mut self.data[off.min(len)..], rows, cols, rs: self.rs, cs: self.cs }
    }
}

/// Copies a view into a row-major `rows x cols` buffer: row slices when the columns are
/// contiguous, 32x32 tiles when the view is a transposed row-major matrix.
pub fn copy_to(m: Mat<'_>, out: &mut [f32]) {
    let (r, c) = (m.rows, m.cols);
    assert_eq!(out.len(), r * c, "copy_to: a {r}x{c} view into {} values", out.len());
    if r == 0 || c == 0 {
        return;
    }
    if m.cs == 1 {
        for (i, row) in out.chunks_exact_mut(c).enumerate() {
            row.copy_from_slice(&m.data[i * m.rs..i * m.rs + c]);
        }
        return;
    }
    const T: usize = 32;
    for i0 in (0..r).step_by(T) {
        for j0 in (0..c).step_by(T) {
            for j in j0..(j0 + T).min(c) {
                for i in i0..(i0 + T).min(r) {
                    out[i * c + j] = m.data[i * m.rs + j * m.cs];
                }
            }
        }
    }
}

/// How many threads one GEMM may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Threads {
    /// The calling thread only (inside an outer parallel loop).
    One,
    /// rayon's pool when the product is large enough to pay for it, else one.
    Auto,
}

/// Multiply-adds below which a second thread costs more than it brings (measured on the
/// 2-core machine: 256x64x256 runs faster on one thread, 256x512x256 on two).
const PARALLEL_MIN_MACS: usize = 1 << 24;

/// `dst = alpha*dst + beta*a@b`, or `dst = beta*a@b` when `alpha` is `None` (dst not read).
pub fn gemm(dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>, alpha: Option<f32>, beta: f32, threads: Threads) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "gemm: a is {m}x{k} but b is {}x{n}", b.rows);
    assert!(dst.rows == m && dst.cols == n, "gemm: dst is {}x{}, the product {m}x{n}", dst.rows, dst.cols);
    if m == 0 || n == 0 {
        return;
    }
    crate::flops::count(m, n, k);
    if k == 0 {
        let s = alpha.unwrap_or(0.0);
        for i in 0..m {
            for j in 0..n {
                let v = &mut dst.data[i * dst.rs + j * dst.cs];
                *v = if alpha.is_some() { s * *v } else { 0.0 };
            }
        }
        return;
    }
    let par = match threads {
        Threads::Auto if m * n * k >= PARALLEL_MIN_MACS => gemm::Parallelism::Rayon(0),
        _ => gemm::Parallelism::None,
    };
    // SAFETY: the three views were bounds-checked when made (every (i, j) below their
    // rows/cols lands inside their slices), dst is a unique borrow so it aliases neither
    // input, and the strides fit in isize because they index real slices.
    #[allow(unsafe_code)]
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.data.as_mut_ptr(),
            dst.cs as isize,
            dst.rs as isize,
            alpha.is_some(),
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            alpha.unwrap_or(0.0),
            beta,
            false,
            false,
            false,
            par,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: Mat<'_>, b: Mat<'_>) -> Vec<f64> {
        let mut c = vec![0.0; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                for p in 0..a.cols {
                    c[i * b.cols + j] += a.data[i * a.rs + p * a.cs] as f64 * b.data[p * b.rs + j * b.cs] as f64;
                }
            }
        }
        c
    }

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| (((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8) % 1000) as f32 / 500.0 - 1.0)
            .collect()
    }

    #[test]
    fn strided_products_match_the_definition() {
        // a^T (as a view) times a column block of b, accumulated onto dst.
        let (m, k, n) = (37, 300, 45);
        let a = values(k * m, 1);
        let b = values(k * 2 * n, 2);
        let av = Mat::new(&a, k, m).t();
        let bv = Mat::new(&b, k, 2 * n).block(0, k, n, n);
        let mut d = values(m * n, 3);
        let d0 = d.clone();
        gemm(MatMut::new(&mut d, m, n), av, bv, Some(0.5), 2.0, Threads::Auto);
        let r = naive(av, bv);
        for i in 0..m * n {
            let want = 0.5 * d0[i] as f64 + 2.0 * r[i];
            assert!((d[i] as f64 - want).abs() <= 1e-4 * (1.0 + want.abs()), "{i}: {} vs {want}", d[i]);
        }
    }

    #[test]
    fn overwrite_ignores_what_dst_held() {
        let a = values(6, 4);
        let b = values(6, 5);
        let mut d = vec![f32::NAN; 4];
        gemm(MatMut::new(&mut d, 2, 2), Mat::new(&a, 2, 3), Mat::new(&b, 3, 2), None, 1.0, Threads::One);
        let r = naive(Mat::new(&a, 2, 3), Mat::new(&b, 3, 2));
        for i in 0..4 {
            assert!((d[i] as f64 - r[i]).abs() < 1e-5);
        }
    }

    #[test]
    #[should_panic(expected = "past a buffer")]
    fn a_view_past_its_buffer_is_refused() {
        let a = vec![0f32; 10];
        let _ = Mat::strided(&a, 3, 4, 4, 1);
    }
}
