//! The dissimilarity scores from tensors: the squared-distance matrix in one batched
//! operation (feature `tch`).

use tch::{Kind, Tensor};

use crate::windows::Window;

/// [`crate::dissimilarity_scores`] with libtorch: all windows gathered at once, the
/// squared-distance matrix `M = ‖x‖² + ‖x‖²ᵀ − 2XXᵀ` from one matrix product, its row sums.
/// Computed in f64 on `z`'s device.
///
/// # Shapes
/// `z: [T, F]` (f32 or f64, any device), `windows: N` of one length `w` → `N` f64 scores.
pub fn dissimilarity_scores_tensor(
    z: &Tensor,
    windows: &[Window],
) -> Result<Vec<f64>, tch::TchError> {
    let Some(first) = windows.first() else {
        return Ok(Vec::new());
    };
    let (_, f) = z.size2()?;
    let (n, w) = (windows.len() as i64, first.len as i64);
    let device = z.device();
    let starts: Vec<i64> = windows.iter().map(|w| w.start as i64).collect();
    let starts = Tensor::from_slice(&starts).to_device(device);
    let offsets = Tensor::arange(w, (Kind::Int64, device));
    let frame_idx = (starts.unsqueeze(1) + offsets.unsqueeze(0)).flatten(0, -1); // [N*w]
    let x = z
        .to_kind(Kind::Double)
        .f_index_select(0, &frame_idx)?
        .view([n, w * f]); // [N, L]
    let sq = (&x * &x).sum_dim_intlist([1].as_slice(), false, Kind::Double); // [N]
    let gram = x.matmul(&x.tr()); // [N, N]
    let m = sq.unsqueeze(1) + sq.unsqueeze(0) - gram * 2.0; // [N, N]
    let rows = m
        .clamp_min(0.0)
        .sum_dim_intlist([1].as_slice(), false, Kind::Double);
    Vec::<f64>::try_from(rows.to_device(tch::Device::Cpu))
}
