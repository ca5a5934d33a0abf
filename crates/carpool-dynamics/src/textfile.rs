//! Reading configuration files (presets here, tasks and roads above) with a size cap.
//!
//! `std::fs::read_to_string` on `/dev/zero` or a multi-gigabyte file allocates until the
//! process aborts, and on a FIFO it blocks. Config files are small: these read regular
//! files only, at most a given number of bytes, and say why they refused.

use std::io::Read;
use std::path::Path;

/// Largest TOML file carpool reads (a task, a road or a vehicle preset), bytes: 16 MiB.
pub const MAX_TOML_BYTES: u64 = 16 << 20;

/// The bytes of the regular file at `path`, if it holds at most `max_bytes`. The error is
/// the reason alone (the caller names the file).
pub fn read_bytes_capped(path: &Path, max_bytes: u64) -> Result<Vec<u8>, String> {
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let meta = file.metadata().map_err(|e| e.to_string())?;
    if !meta.is_file() {
        return Err("not a regular file (a directory, device or pipe)".to_owned());
    }
    if meta.len() > max_bytes {
        return Err(format!("the file has {} bytes; at most {max_bytes} are read", meta.len()));
    }
    // The cap again while reading: the file may grow after the metadata was read.
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(max_bytes + 1).read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    if bytes.len() as u64 > max_bytes {
        return Err(format!("the file has more than {max_bytes} bytes; at most {max_bytes} are read"));
    }
    Ok(bytes)
}

/// [`read_bytes_capped`], as UTF-8 text.
pub fn read_text_capped(path: &Path, max_bytes: u64) -> Result<String, String> {
    let bytes = read_bytes_capped(path, max_bytes)?;
    String::from_utf8(bytes).map_err(|e| format!("not UTF-8 text: {e}"))
}
