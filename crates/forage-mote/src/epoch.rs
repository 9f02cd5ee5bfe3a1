//! The epoch of a host's fencing tokens, kept in a state file across restarts
//! (docs/protocol.md section 3.7: a restarted beacon must never issue a token it issued
//! before).

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::Path;
use std::format;

/// The epoch of a new run whose fencing state is kept in the file at `path`: one more than
/// the file holds (a missing file holds 0), written back before it is returned, atomically
/// (a temporary file, synced, renamed over it), so a crash leaves the old epoch or the new
/// one and a restart never reuses one. One host per file: two at once may get one epoch.
pub fn next_epoch(path: &Path) -> io::Result<u32> {
    let named = |error: io::Error| io::Error::new(error.kind(), format!("state file {}: {error}", path.display()));
    let invalid = |what: String| named(io::Error::new(io::ErrorKind::InvalidData, what));
    let last = match fs::read_to_string(path) {
        Ok(text) => text.trim().parse::<u32>().map_err(|_| {
            invalid(format!("holds {:?}, not an epoch (a whole number from 0 to {})", text.trim(), u32::MAX))
        })?,
        Err(error) if error.kind() == io::ErrorKind::NotFound => 0,
        Err(error) => return Err(named(error)),
    };
    let epoch = last.checked_add(1).ok_or_else(|| invalid(format!("epoch {last} is the last there is")))?;
    let mut temporary = path.as_os_str().to_owned();
    temporary.push(".tmp");
    let write = || -> io::Result<()> {
        let mut file = File::create(&temporary)?;
        writeln!(file, "{epoch}")?;
        file.sync_all()?;
        fs::rename(&temporary, path)?;
        // The rename itself is on disk once the directory is synced.
        let directory = path.parent().filter(|parent| !parent.as_os_str().is_empty()).unwrap_or(Path::new("."));
        File::open(directory)?.sync_all()
    };
    write().map_err(named)?;
    Ok(epoch)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A path in the system's temporary directory that no other test uses; gone before.
    pub(crate) fn scratch(name: &str) -> std::path::PathBuf {
        let path = std::env::temp_dir().join(format!("forage-mote-{}-{name}", std::process::id()));
        let _ = fs::remove_file(&path);
        path
    }

    #[test]
    fn a_state_file_without_an_epoch_is_an_error_naming_it_and_stays_as_it_was() {
        let state = scratch("bad-epoch");
        for text in ["three\n", "", "-1", &u32::MAX.to_string()] {
            fs::write(&state, text).unwrap();
            let error = next_epoch(&state).unwrap_err();
            assert_eq!(error.kind(), io::ErrorKind::InvalidData, "{text:?}");
            assert!(error.to_string().starts_with(&format!("state file {}: ", state.display())), "{error}");
            assert_eq!(fs::read_to_string(&state).unwrap(), text);
        }
        fs::remove_file(&state).unwrap();
        let directory = std::env::temp_dir();
        let error = next_epoch(&directory).unwrap_err();
        assert!(error.to_string().starts_with(&format!("state file {}: ", directory.display())), "{error}");
    }
}
