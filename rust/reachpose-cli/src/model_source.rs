//! Resolving `--model M`: `builtin:NAME` or the path of a reachpose-model/1 file.

use std::path::Path;

use reachpose::Model;

use crate::error::{CliError, CliResult};

const BUILTIN_PREFIX: &str = "builtin:";

/// Loads and validates the model named by `source`. The core's `ModelError` names the
/// part of the file at fault; the message adds which file.
pub fn load_model(source: &str) -> CliResult<Model> {
    if let Some(name) = source.strip_prefix(BUILTIN_PREFIX) {
        return Model::builtin(name).map_err(|e| CliError::bad_input(format!("--model: {e}")));
    }
    let path = Path::new(source);
    let text = std::fs::read_to_string(path).map_err(|e| {
        CliError::bad_input(format!(
            "--model: cannot read model file {}: {e}",
            path.display()
        ))
    })?;
    Model::from_json(&text)
        .map_err(|e| CliError::bad_input(format!("model file {}: {e}", path.display())))
}
