//! Reading a text file a user names (a pipeline, a robot description, a scenario): only a
//! regular file, and only up to a size, so a FIFO never blocks the reader and `/dev/zero`
//! never fills its memory.

use std::io::Read;
use std::path::Path;

/// The largest text file pliant reads as configuration [bytes].
pub const MAX_TEXT_FILE_BYTES: u64 = 4 << 20;

/// Why a file could not be read, said so a user knows what to do.
#[derive(Debug)]
pub enum ReadError {
    /// It could not be opened or read (missing, no permission, …).
    Io(std::io::Error),
    /// It is a FIFO, a device, a socket or a folder: pliant reads regular files only.
    NotARegularFile(&'static str),
    /// It holds more than `cap` bytes.
    TooLarge {
        /// The cap.
        cap: u64,
    },
    /// It is not UTF-8: the offset of its first bad byte.
    NotUtf8 {
        /// Bytes of valid text before it.
        valid_up_to: usize,
        /// The bytes read.
        bytes: Vec<u8>,
    },
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::Io(e) => write!(f, "{e}"),
            ReadError::NotARegularFile(kind) => {
                write!(f, "it is {kind}, not a regular file: name a file")
            }
            ReadError::TooLarge { cap } => write!(
                f,
                "it is larger than {} MiB, more than any configuration file needs",
                cap >> 20
            ),
            ReadError::NotUtf8 { valid_up_to, .. } => write!(
                f,
                "it is not UTF-8 text (first bad byte at offset {valid_up_to})"
            ),
        }
    }
}

impl std::error::Error for ReadError {}

/// What a non-regular file is, in words.
fn kind_of(t: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a folder"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// O_NONBLOCK where its value is known (Linux on these architectures): opening a FIFO never
/// waits for a writer. Elsewhere 0: the regular-file check before opening still holds.
const O_NONBLOCK: i32 = if cfg!(all(
    target_os = "linux",
    any(
        target_arch = "x86_64",
        target_arch = "aarch64",
        target_arch = "x86",
        target_arch = "arm",
        target_arch = "riscv64"
    )
)) {
    0o4000
} else {
    0
};

/// The bytes of the regular file at `path` (symbolic links followed), at most `cap` of them.
pub fn read_bytes(path: impl AsRef<Path>, cap: u64) -> Result<Vec<u8>, ReadError> {
    let path = path.as_ref();
    let meta = std::fs::metadata(path).map_err(ReadError::Io)?;
    if !meta.is_file() {
        return Err(ReadError::NotARegularFile(kind_of(meta.file_type())));
    }
    use std::os::unix::fs::OpenOptionsExt;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(O_NONBLOCK)
        .open(path)
        .map_err(ReadError::Io)?;
    // What was opened, not what the name pointed to a moment before.
    let meta = file.metadata().map_err(ReadError::Io)?;
    if !meta.is_file() {
        return Err(ReadError::NotARegularFile(kind_of(meta.file_type())));
    }
    if meta.len() > cap {
        return Err(ReadError::TooLarge { cap });
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(ReadError::Io)?;
    if bytes.len() as u64 > cap {
        return Err(ReadError::TooLarge { cap });
    }
    Ok(bytes)
}

/// The text of the regular file at `path`, at most [`MAX_TEXT_FILE_BYTES`].
pub fn read_text(path: impl AsRef<Path>) -> Result<String, ReadError> {
    let bytes = read_bytes(path, MAX_TEXT_FILE_BYTES)?;
    String::from_utf8(bytes).map_err(|e| ReadError::NotUtf8 {
        valid_up_to: e.utf8_error().valid_up_to(),
        bytes: e.into_bytes(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_regular_files_within_the_cap_are_read() {
        let dir = std::env::temp_dir().join(format!("pliant-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("a.ron");
        std::fs::write(&file, "(x: 1)").unwrap();
        assert_eq!(read_text(&file).unwrap(), "(x: 1)");
        assert!(matches!(
            read_text(&dir),
            Err(ReadError::NotARegularFile("a folder"))
        ));
        assert!(matches!(
            read_text("/dev/zero"),
            Err(ReadError::NotARegularFile("a device"))
        ));
        let link = dir.join("zero.ron");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        assert!(matches!(
            read_text(&link),
            Err(ReadError::NotARegularFile(_))
        ));
        let fifo = dir.join("fifo.ron");
        let _ = std::fs::remove_file(&fifo);
        assert!(
            std::process::Command::new("mkfifo")
                .arg(&fifo)
                .status()
                .unwrap()
                .success()
        );
        assert!(matches!(
            read_text(&fifo),
            Err(ReadError::NotARegularFile("a FIFO"))
        ));
        assert!(matches!(
            read_bytes(&file, 3),
            Err(ReadError::TooLarge { cap: 3 })
        ));
        std::fs::write(&file, [b'a', 0xff]).unwrap();
        assert!(matches!(
            read_text(&file),
            Err(ReadError::NotUtf8 { valid_up_to: 1, .. })
        ));
        assert!(matches!(
            read_text(dir.join("missing")),
            Err(ReadError::Io(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
