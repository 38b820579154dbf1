//! Regenerates `scenes/vehicle_interior/cabin.glb`:
//! `cargo run -p reachpose-export --example vehicle_interior`.

use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/vehicle_interior/cabin.glb");
    std::fs::write(&path, reachpose_export::cabin::cabin_glb()?)?;
    println!("wrote {}", path.display());
    Ok(())
}
