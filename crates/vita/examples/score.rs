//! Open a feature store, load a checkpoint (any method's) and score one stored trajectory:
//! its values and their VOC.
//!
//! ```sh
//! cargo run --example score -- STORE CHECKPOINT [TRAJECTORY_ID]
//! ```

use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [store, checkpoint, rest @ ..] = args.as_slice() else {
        return Err("usage: score STORE CHECKPOINT [TRAJECTORY_ID]".into());
    };
    let store = vita::Store::open(Path::new(store))?;
    let entry = match rest.first() {
        Some(id) => store
            .entry(id)
            .ok_or(format!("no trajectory '{id}' in the store"))?,
        None => store.entries().first().ok_or("the store is empty")?,
    };
    let features = store.features(entry)?;
    let method = vita::Method::from_checkpoint(Path::new(checkpoint), vita::Device::Cpu)?;
    // A checkpoint means nothing on features of another encoder than its training stores'.
    method.check_encoder(&store.meta().encoder_hash)?;
    let values = method.score(&features)?;
    let voc = vita::crates::metrics::voc_spearman(&entry.id, &values)?;
    println!(
        "{} ({}, \"{}\"): {} frames",
        entry.id,
        method.kind(),
        entry.task,
        values.len()
    );
    for (t, v) in values.iter().enumerate() {
        println!("{t:>5}  {v:.4}");
    }
    println!("VOC {voc:.4}");
    Ok(())
}
