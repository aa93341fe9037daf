//! Synthetic training data shared by the tests of vita-ttt and vita-baselines (which include
//! this file by path).

use vita_ttt::Sequence;

/// A trajectory of `dim`-wide embeddings whose frames rotate from one direction to another
/// as the task progresses, with noise, and a task text of its own: progress is in the
/// frames, not in their index. Deterministic for `seed`.
pub fn trajectory(seed: u64, frames: usize, dim: usize) -> Sequence {
    let mut state = seed
        .wrapping_mul(2862933555777941757)
        .wrapping_add(3037000493);
    let mut noise = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) as f32
    };
    let text: Vec<f32> = (0..dim).map(|_| noise()).collect();
    let mut image = Vec::with_capacity(frames * dim);
    for t in 0..frames {
        let angle = std::f32::consts::FRAC_PI_2 * t as f32 / (frames - 1) as f32;
        let mut row: Vec<f32> = (0..dim).map(|_| 0.15 * noise()).collect();
        row[0] += angle.cos();
        row[1] += angle.sin();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        image.extend(row.iter().map(|v| v / norm));
    }
    Sequence::from_embeddings(&image, &text)
}
