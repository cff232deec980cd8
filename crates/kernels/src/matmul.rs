//! A safe, bounds-checked door to the `gemm` crate (the matrix multiplication candle itself
//! runs on the CPU) for kernels that multiply slices of their own buffers: a convolution tile
//! written straight into its place in the output, with the bias already there.
//!
//! candle's `matmul` only takes whole tensors and always allocates its result; calling gemm
//! directly lets a kernel choose the destination, its strides and whether to accumulate.

#![allow(unsafe_code)]

/// A strided matrix: element (i, j) is `data[i · row_stride + j · col_stride]`.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    /// Backing storage; every element of the matrix must lie inside it.
    pub data: &'a [f32],
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Distance between rows.
    pub row_stride: usize,
    /// Distance between columns.
    pub col_stride: usize,
}

impl<'a> Mat<'a> {
    /// A dense row-major matrix.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Mat { data, rows, cols, row_stride: cols, col_stride: 1 }
    }
}

/// The destination of [`matmul_into`], laid out like [`Mat`].
#[derive(Debug)]
pub struct MatMut<'a> {
    /// Backing storage.
    pub data: &'a mut [f32],
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Distance between rows.
    pub row_stride: usize,
    /// Distance between columns.
    pub col_stride: usize,
}

fn fits(len: usize, rows: usize, cols: usize, rs: usize, cs: usize) -> bool {
    rows == 0 || cols == 0 || (rows - 1).checked_mul(rs).zip((cols - 1).checked_mul(cs)).and_then(|(a, b)| a.checked_add(b)).is_some_and(|last| last < len)
}

/// Whether distinct (row, column) pairs of a `rows × cols` view with these strides address
/// distinct elements (rows laid one after the other, or columns): a destination that maps two
/// elements to one would be written from several threads at once.
fn distinct(rows: usize, cols: usize, rs: usize, cs: usize) -> bool {
    rows <= 1 && (cols <= 1 || cs >= 1) || cols <= 1 && rs >= 1 || cs >= 1 && rs >= cols.saturating_mul(cs) || rs >= 1 && cs >= rows.saturating_mul(rs)
}

/// `dst = a · b`, or `dst += a · b` when `accumulate`, on up to `threads` rayon threads.
///
/// # Panics
/// When the shapes do not chain, a matrix reaches outside its storage, or the destination's
/// strides send two elements to one place (each a bug in the caller, never a property of user
/// input).
pub fn matmul_into(dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>, accumulate: bool, threads: usize) {
    assert!(
        a.rows == dst.rows && b.cols == dst.cols && a.cols == b.rows,
        "matmul_into: {}×{} · {}×{} → {}×{}",
        a.rows,
        a.cols,
        b.rows,
        b.cols,
        dst.rows,
        dst.cols
    );
    assert!(fits(a.data.len(), a.rows, a.cols, a.row_stride, a.col_stride), "matmul_into: lhs outside its storage");
    assert!(fits(b.data.len(), b.rows, b.cols, b.row_stride, b.col_stride), "matmul_into: rhs outside its storage");
    assert!(fits(dst.data.len(), dst.rows, dst.cols, dst.row_stride, dst.col_stride), "matmul_into: dst outside its storage");
    assert!(distinct(dst.rows, dst.cols, dst.row_stride, dst.col_stride), "matmul_into: dst strides {}×{} alias its elements", dst.row_stride, dst.col_stride);
    if dst.rows == 0 || dst.cols == 0 {
        return;
    }
    if a.cols == 0 {
        if !accumulate {
            for i in 0..dst.rows {
                for j in 0..dst.cols {
                    dst.data[i * dst.row_stride + j * dst.col_stride] = 0.0;
                }
            }
        }
        return;
    }
    // SAFETY: every element gemm reads or writes lies inside the slices (checked above, with
    // non-negative strides); `dst` is borrowed mutably, so it aliases neither `a` nor `b`.
    unsafe {
        gemm::gemm(
            dst.rows,
            dst.cols,
            a.cols,
            dst.data.as_mut_ptr(),
            dst.col_stride as isize,
            dst.row_stride as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_products_and_accumulation_match_the_definition() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        // b stored transposed (column-major), to exercise the strides.
        let bt: Vec<f32> = (0..n * k).map(|i| (i as f32 * 0.11).cos()).collect();
        // dst is a 5×3 window of a wider 5×4 buffer.
        let mut dst = vec![1f32; m * 4];
        let b = Mat { data: &bt, rows: k, cols: n, row_stride: 1, col_stride: k };
        matmul_into(MatMut { data: &mut dst, rows: m, cols: n, row_stride: 4, col_stride: 1 }, Mat::row_major(&a, m, k), b, true, 2);
        for i in 0..m {
            for j in 0..n {
                let want: f32 = 1.0 + (0..k).map(|p| a[i * k + p] * bt[j * k + p]).sum::<f32>();
                assert!((dst[i * 4 + j] - want).abs() < 1e-5);
            }
            assert_eq!(dst[i * 4 + 3], 1.0, "the column outside the window is untouched");
        }
    }

    #[test]
    #[should_panic(expected = "alias its elements")]
    fn a_destination_whose_rows_overlap_is_refused() {
        let (a, b) = (vec![1f32; 4], vec![1f32; 4]);
        let mut d = vec![0f32; 2];
        // Row stride 0: both rows of the product would land on the same two floats.
        matmul_into(
            MatMut { data: &mut d, rows: 2, cols: 2, row_stride: 0, col_stride: 1 },
            Mat { data: &a, rows: 2, cols: 2, row_stride: 2, col_stride: 1 },
            Mat { data: &b, rows: 2, cols: 2, row_stride: 2, col_stride: 1 },
            false,
            2,
        );
    }

    #[test]
    fn strides_that_address_distinct_elements_pass() {
        assert!(distinct(3, 4, 4, 1) && distinct(3, 4, 1, 3) && distinct(1, 5, 0, 1) && distinct(5, 1, 1, 0));
        assert!(!distinct(2, 2, 0, 1) && !distinct(2, 3, 2, 1) && !distinct(2, 2, 1, 1));
    }

    #[test]
    #[should_panic(expected = "outside its storage")]
    fn a_matrix_past_its_storage_is_refused() {
        let a = vec![0f32; 6];
        let mut dst = vec![0f32; 4];
        matmul_into(MatMut { data: &mut dst, rows: 2, cols: 2, row_stride: 2, col_stride: 1 }, Mat::row_major(&a, 2, 4), Mat::row_major(&a, 4, 2), false, 1);
    }
}
