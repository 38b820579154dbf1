//! Output files that are replaced only once complete: every file the CLI writes (the
//! solve-batch JSON Lines, the exports) goes to a temporary file beside its target and is
//! renamed over it at the end, so a failed run leaves neither a half-written file nor a
//! lost previous one.
//!
//! The temporary files are named `.<name>.<pid>.tmp` and listed, so that an interrupt
//! can remove them ([`remove_temporaries`]); they are created as any new file is (0666
//! less the umask), and renamed by the exporters' [`rename_into`], which does not
//! replace a file that appeared since [`check_writable`] looked unless `--force` says so.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use reachpose_export::replace::rename_into;

use crate::error::{CliError, CliResult};

/// The temporary files being written, for [`remove_temporaries`] on an interrupt.
static TEMPORARIES: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());
/// Held while a run's files are renamed over their targets, so that an interrupt comes
/// before the first rename or after the last, never between two (which had left a new
/// .glb beside an old .usda).
static RENAMING: Mutex<()> = Mutex::new(());

fn register(path: &Path) {
    if let Ok(mut list) = TEMPORARIES.lock() {
        list.push(path.to_path_buf());
    }
}

fn unregister(path: &Path) {
    if let Ok(mut list) = TEMPORARIES.lock() {
        list.retain(|p| p != path);
    }
}

/// Removes every temporary file still being written, once no rename is under way (the
/// process is about to end on SIGINT, SIGTERM or SIGHUP, which run no destructor: an
/// interrupted `solve-batch` left its hidden temporary beside `--output`). Returns how
/// many it removed: their targets are as they were. The renaming lock stays held, so
/// that no rename starts after.
pub fn remove_temporaries() -> usize {
    // Poisoned locks still guard: a panic elsewhere does not stop the cleanup.
    let renaming = RENAMING
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    std::mem::forget(renaming);
    let list = TEMPORARIES
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    list.iter()
        .filter(|path| std::fs::remove_file(path).is_ok())
        .count()
}

/// A file being written for `target`. Dropped before [`ReplacingFile::persist`], it is
/// removed and the target is untouched.
pub struct ReplacingFile {
    /// The option naming the file, for errors.
    flag: String,
    target: PathBuf,
    /// Whether a file at `target` is replaced (`--force`, or `--output`, which always is).
    overwrite: bool,
    /// `None`: writing into the target itself (not a regular file: /dev/null, a FIFO).
    temp_path: Option<PathBuf>,
    writer: BufWriter<File>,
    persisted: bool,
}

impl ReplacingFile {
    /// Opens the temporary file for `target` (`flag` names the option in errors), which
    /// replaces a file at `target` only if `overwrite`. Bad input if `target` is a
    /// directory or its directory cannot be written to.
    pub fn create(flag: &str, target: &Path, overwrite: bool) -> CliResult<ReplacingFile> {
        let resolved = reachpose_export::replace::through_link(target);
        let target = resolved.as_path();
        let shown = target.display();
        if target.is_dir() {
            return Err(CliError::bad_input(format!(
                "{flag}: {shown} is a directory"
            )));
        }
        let cannot_write =
            |e: std::io::Error| CliError::bad_input(format!("{flag}: cannot write {shown}: {e}"));
        if is_special_file(target) {
            let file = File::options()
                .write(true)
                .open(target)
                .map_err(cannot_write)?;
            return Ok(ReplacingFile {
                flag: flag.to_owned(),
                target: target.to_path_buf(),
                overwrite,
                temp_path: None,
                writer: BufWriter::new(file),
                persisted: false,
            });
        }
        let temp_path = temp_path_beside(flag, target)?;
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&temp_path)
            .map_err(cannot_write)?;
        reachpose_export::replace::keep_permissions(&file, target);
        register(&temp_path);
        Ok(ReplacingFile {
            flag: flag.to_owned(),
            target: target.to_path_buf(),
            overwrite,
            temp_path: Some(temp_path),
            writer: BufWriter::new(file),
            persisted: false,
        })
    }

    /// Appends `bytes`. A failure here is not the input's fault (a full disk): internal.
    pub fn write_all(&mut self, bytes: &[u8]) -> CliResult<()> {
        self.writer.write_all(bytes).map_err(|e| {
            let writing_to = self.temp_path.as_deref().unwrap_or(&self.target);
            CliError::internal(format!("cannot write to {}: {e}", writing_to.display()))
        })
    }

    /// Flushes the file to disk, the target still untouched: a failed write shows here.
    pub fn complete(&mut self) -> CliResult<()> {
        let target = self.target.display();
        let failed = |e: std::io::Error| CliError::internal(format!("cannot write {target}: {e}"));
        self.writer.flush().map_err(failed)?;
        if self.temp_path.is_some() {
            self.writer.get_ref().sync_all().map_err(failed)?;
        }
        Ok(())
    }

    /// Flushes the file to disk and renames it over the target.
    pub fn persist(self) -> CliResult<()> {
        let _renaming = RENAMING
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        self.persist_renaming()
    }

    /// [`Self::persist`], the renaming lock held by the caller. A file that appeared at
    /// the target since it was checked is bad input, as one there before is, unless the
    /// target is to be overwritten; the temporary file is gone either way.
    fn persist_renaming(mut self) -> CliResult<()> {
        self.complete()?;
        // The temporary file is gone after the rename, whether or not it was refused.
        self.persisted = true;
        let Some(temp_path) = &self.temp_path else {
            return Ok(());
        };
        let renamed = match tempfile::TempPath::try_from_path(temp_path) {
            Ok(temp) => rename_into(temp, &self.target, self.overwrite),
            Err(e) => {
                let _ = std::fs::remove_file(temp_path);
                Err(e)
            }
        };
        unregister(temp_path);
        let target = self.target.display();
        renamed.map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => CliError::bad_input(format!(
                "{}: {target} exists; add --force to replace it",
                self.flag
            )),
            _ => CliError::internal(format!("cannot write {target}: {e}")),
        })
    }
}

impl Drop for ReplacingFile {
    fn drop(&mut self) {
        if let (false, Some(temp_path)) = (self.persisted, &self.temp_path) {
            // Best effort: the run has already failed and says why.
            let _ = std::fs::remove_file(temp_path);
            unregister(temp_path);
        }
    }
}

/// The output files of one run: each written completely to its temporary file as it
/// comes, all renamed over their targets together at the end, so that a run failing
/// partway (a full disk, an export that cannot be built) leaves no target replaced,
/// rather than some files from this run beside others from the run before.
pub struct Outputs {
    files: Vec<ReplacingFile>,
    /// Whether the files [`Outputs::add`] writes replace existing ones (`--force`).
    force: bool,
}

impl Outputs {
    /// No files yet; those added replace existing files only with `force`.
    pub fn new(force: bool) -> Outputs {
        Outputs {
            files: Vec::new(),
            force,
        }
    }

    /// Writes `bytes` as the whole of `path`'s temporary file.
    pub fn add(&mut self, flag: &str, path: &Path, bytes: &[u8]) -> CliResult<()> {
        let mut file = ReplacingFile::create(flag, path, self.force)?;
        file.write_all(bytes)?;
        self.add_file(file)
    }

    /// Adds a file written already.
    pub fn add_file(&mut self, mut file: ReplacingFile) -> CliResult<()> {
        file.complete()?;
        self.files.push(file);
        Ok(())
    }

    /// Renames every file over its target, an interrupt never between two. The files
    /// that may replace none (no `--force`) go first: if one of them is refused (a file
    /// appeared at its target), those placed before it are removed again, since nothing
    /// was there, and none of the files that replace (`--output`, `--force`) has been
    /// renamed yet, so no existing file is lost.
    pub fn persist(mut self) -> CliResult<()> {
        let _renaming = RENAMING
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        self.files.sort_by_key(|file| file.overwrite);
        let mut placed: Vec<PathBuf> = Vec::new();
        for file in self.files {
            let (target, no_clobber) = (file.target.clone(), !file.overwrite);
            if let Err(e) = file.persist_renaming() {
                for path in &placed {
                    let _ = std::fs::remove_file(path);
                }
                return Err(e);
            }
            if no_clobber {
                placed.push(target);
            }
        }
        Ok(())
    }
}

/// Writes `bytes` as the whole of `path` through a [`ReplacingFile`], replacing a file
/// there only if `overwrite`.
pub fn write_replacing(flag: &str, path: &Path, bytes: &[u8], overwrite: bool) -> CliResult<()> {
    let mut file = ReplacingFile::create(flag, path, overwrite)?;
    file.write_all(bytes)?;
    file.persist()
}

/// Bad input if `path` exists and `force` is not set, names a directory, or cannot be
/// written (its directory missing or read-only): found before any solve, not after the
/// other outputs were written.
pub fn check_writable(flag: &str, path: &Path, force: bool) -> CliResult<()> {
    if path.is_dir() {
        return Err(CliError::bad_input(format!(
            "{flag}: {} is a directory",
            path.display()
        )));
    }
    if path.exists() && !force {
        return Err(CliError::bad_input(format!(
            "{flag}: {} exists; add --force to replace it",
            path.display()
        )));
    }
    if is_special_file(path) {
        // Written into where it is; opening a FIFO now would wait for its reader.
        return Ok(());
    }
    // Opening the temporary file tells; dropped, it is removed again.
    ReplacingFile::create(flag, path, force).map(drop)
}

/// Whether `path` names an existing file that is not a regular one (a device such as
/// /dev/null, a FIFO, or a link to one): such a file is written into, never replaced by
/// a renamed temporary file (as root, that replaced the device itself).
pub fn is_special_file(path: &Path) -> bool {
    std::fs::metadata(path).is_ok_and(|m| !m.is_file() && !m.is_dir())
}

/// The temporary file beside `path` that an output is written to before it is renamed.
fn temp_path_beside(flag: &str, path: &Path) -> CliResult<PathBuf> {
    reachpose_export::replace::temp_path_beside(path).ok_or_else(|| {
        CliError::bad_input(format!("{flag}: {} does not name a file", path.display()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The names in `folder`, sorted: no temporary file may be left among them.
    fn names_in(folder: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(folder)
            .unwrap()
            .map(|entry| entry.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn a_file_that_appears_after_the_check_is_not_replaced() {
        let folder = tempfile::tempdir().unwrap();
        let target = folder.path().join("pose.glb");
        check_writable("--gltf", &target, false).unwrap();
        let mut outputs = Outputs::new(false);
        outputs.add("--gltf", &target, b"ours").unwrap();
        // Another program writes the file while the solve runs.
        std::fs::write(&target, b"theirs").unwrap();
        let refused = outputs.persist().unwrap_err();
        assert_eq!(refused.exit_code(), crate::error::BAD_INPUT);
        assert!(
            refused.to_string().contains("pose.glb exists; add --force"),
            "{refused}"
        );
        assert_eq!(std::fs::read(&target).unwrap(), b"theirs");
        assert_eq!(names_in(folder.path()), ["pose.glb"]);
    }

    #[test]
    fn a_refused_file_takes_back_the_new_files_placed_before_it() {
        let folder = tempfile::tempdir().unwrap();
        let (glb, usda, jsonl) = (
            folder.path().join("pose.glb"),
            folder.path().join("pose.usda"),
            folder.path().join("out.jsonl"),
        );
        std::fs::write(&jsonl, b"the last run's lines").unwrap();
        let mut outputs = Outputs::new(false);
        let mut lines = ReplacingFile::create("--output", &jsonl, true).unwrap();
        lines.write_all(b"this run's lines").unwrap();
        outputs.add_file(lines).unwrap();
        outputs.add("--gltf", &glb, b"ours").unwrap();
        outputs.add("--usd", &usda, b"ours").unwrap();
        std::fs::write(&usda, b"theirs").unwrap();
        assert!(outputs.persist().is_err());
        // Nothing of this run is left, and nothing that was there is replaced.
        assert_eq!(std::fs::read(&usda).unwrap(), b"theirs");
        assert_eq!(std::fs::read(&jsonl).unwrap(), b"the last run's lines");
        assert_eq!(names_in(folder.path()), ["out.jsonl", "pose.usda"]);
    }

    #[test]
    fn force_replaces_a_file_that_appeared_and_output_always_does() {
        let folder = tempfile::tempdir().unwrap();
        let (glb, jsonl) = (
            folder.path().join("pose.glb"),
            folder.path().join("out.jsonl"),
        );
        let mut outputs = Outputs::new(true);
        let mut lines = ReplacingFile::create("--output", &jsonl, true).unwrap();
        lines.write_all(b"this run's lines").unwrap();
        outputs.add_file(lines).unwrap();
        outputs.add("--gltf", &glb, b"ours").unwrap();
        std::fs::write(&glb, b"theirs").unwrap();
        std::fs::write(&jsonl, b"theirs").unwrap();
        outputs.persist().unwrap();
        assert_eq!(std::fs::read(&glb).unwrap(), b"ours");
        assert_eq!(std::fs::read(&jsonl).unwrap(), b"this run's lines");
        assert_eq!(names_in(folder.path()), ["out.jsonl", "pose.glb"]);
    }
}
