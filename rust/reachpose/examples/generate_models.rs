//! Regenerates the built-in model files from `reachpose::anthropometry`:
//! `cargo run -p reachpose --example generate_models`.

use std::path::Path;

use reachpose::Model;
use reachpose::anthropometry::{BUILTINS, builtin_model_file};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for spec in &BUILTINS {
        let file = builtin_model_file(spec);
        // Validate before writing: a generated model must compile.
        Model::compile(&file)?;
        let path = dir.join(format!("{}.json", spec.name));
        std::fs::write(&path, serde_json::to_string_pretty(&file)? + "\n")?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
