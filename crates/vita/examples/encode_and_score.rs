//! A folder of frames (in natural order) and a task text through the frozen encoder, then
//! scored by a checkpoint: one value per frame.
//!
//! ```sh
//! cargo run --example encode_and_score -- FRAMES_DIR "put the cup in the sink" ENCODER CHECKPOINT
//! ```

use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [frames, task, encoder, checkpoint] = args.as_slice() else {
        return Err("usage: encode_and_score FRAMES_DIR TASK ENCODER CHECKPOINT".into());
    };
    let device = vita::Device::Cpu;
    let encoder_dir = Path::new(encoder);
    let encoder = vita::Encoder::load(encoder_dir, device)?;
    let files = vita::crates::store::image_files(Path::new(frames))?;
    let features = vita::encode_frames(&encoder, &files, task)?;
    let method = vita::Method::from_checkpoint(Path::new(checkpoint), device)?;
    method.check_encoder(&vita::encoder_dir_hash(encoder_dir)?)?;
    for (file, value) in files.iter().zip(method.score(&features)?) {
        println!("{}  {value:.4}", file.display());
    }
    Ok(())
}
