//! Output files replaced only once complete: written to a temporary file beside the
//! target and renamed over it, so a failed write (a full disk) leaves the file that was
//! there, not half of the new one. The CLI streams into such a file
//! (`output_file::ReplacingFile`); Python's exports write theirs whole ([`replace_with`]).
//! Both rename through [`rename_into`].

use std::fs::File;
use std::path::{Path, PathBuf};

/// `target`, or the file it names when it is a symbolic link: renaming over the link
/// replaced the link with a file and left the file it named as it was.
pub fn through_link(target: &Path) -> PathBuf {
    match std::fs::symlink_metadata(target) {
        Ok(meta) if meta.file_type().is_symlink() => {
            std::fs::canonicalize(target).unwrap_or_else(|_| target.to_path_buf())
        }
        _ => target.to_path_buf(),
    }
}

/// The folder `path` is in: its parent, or the working folder for a bare file name.
pub fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    }
}

/// The temporary file beside `path` (`.<name>.<pid>.tmp`), or None when `path` names
/// no file.
pub fn temp_path_beside(path: &Path) -> Option<PathBuf> {
    let directory = folder_of(path);
    let mut temp_name = std::ffi::OsString::from(".");
    temp_name.push(path.file_name()?);
    temp_name.push(format!(".{}.tmp", std::process::id()));
    Some(directory.join(temp_name))
}

/// Gives `temp` the permissions of the file it will replace, if there is one (a file
/// others may read keeps that, as one written in place would).
pub fn keep_permissions(temp: &File, target: &Path) {
    if let Ok(meta) = std::fs::metadata(target) {
        let _ = temp.set_permissions(meta.permissions());
    }
}

/// Writes `bytes` at `path` (through a link), replacing the file there only once they are
/// all written: into a temporary file beside it of a name no other call shares (two
/// threads writing one path had shared one, each removing the other's), renamed over it.
/// Without `overwrite`, a file at `path` is refused with `AlreadyExists`, also one that
/// appears while the bytes are written (the rename does not clobber it).
pub fn replace_with(path: &Path, bytes: &[u8], overwrite: bool) -> std::io::Result<()> {
    use std::io::Write;
    let target = through_link(path);
    let name = target.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "it does not name a file")
    })?;
    let directory = folder_of(&target);
    let mut prefix = std::ffi::OsString::from(".");
    prefix.push(name);
    prefix.push(".");
    // Removed when dropped unless persisted: no temporary is left by a failed write.
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        // Created as any new file is (0666 less the umask), not tempfile's private 0600,
        // which the rename would leave on the user's file.
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut temp = builder.tempfile_in(directory)?;
    keep_permissions(temp.as_file(), &target);
    temp.write_all(bytes)?;
    temp.as_file().sync_all()?;
    rename_into(temp.into_temp_path(), &target, overwrite)
}

/// Renames the temporary file `temp` to `target`. Without `overwrite`, a file at `target`
/// is refused with `AlreadyExists`, also one that appeared since it was last looked at
/// (the rename itself does not clobber it). On failure the temporary file is removed.
pub fn rename_into(
    temp: tempfile::TempPath,
    target: &Path,
    overwrite: bool,
) -> std::io::Result<()> {
    let renamed = if overwrite {
        temp.persist(target)
    } else {
        match temp.persist_noclobber(target) {
            // A filesystem with neither a no-clobber rename nor hard links (some network
            // mounts): a plain rename, the target still absent a moment before.
            Err(failed)
                if failed.error.kind() != std::io::ErrorKind::AlreadyExists
                    && std::fs::symlink_metadata(target).is_err() =>
            {
                failed.path.persist(target)
            }
            other => other,
        }
    };
    renamed.map_err(|error| error.error)
}
