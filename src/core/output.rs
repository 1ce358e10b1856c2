//! Output files written atomically: the bytes go to a temporary file in the target's
//! directory, every write, flush and `fsync` error is reported, and only a complete
//! file is renamed over the target. A failed write therefore never leaves a truncated
//! file and never destroys the previous one.
//!
//! Targets that are not regular files (`/dev/stdout`, `/dev/full`, a FIFO) cannot be
//! replaced by a rename; they are written in place, still with every error reported.

use std::fs::File;
use std::io::BufWriter;
#[cfg(test)]
use std::io::Write;
use std::path::{Path, PathBuf};

use super::error::{Error, Result};

/// A file being written; [`AtomicFile::commit`] makes it appear at its target.
/// Dropping it without committing removes the temporary file.
pub struct AtomicFile {
    target: PathBuf,
    /// The temporary file (None when the target is written in place).
    temp: Option<PathBuf>,
    writer: Option<BufWriter<File>>,
}

impl AtomicFile {
    /// Starts writing `target`.
    pub fn create(target: &Path) -> Result<Self> {
        let in_place = std::fs::metadata(target).is_ok_and(|m| !m.is_file() && !m.is_dir());
        if target.is_dir() {
            return Err(Error::invalid(
                "output",
                format!("{} is a directory; expected a file name", target.display()),
            ));
        }
        if in_place {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(target)
                .map_err(|e| Error::io(target, e))?;
            return Ok(AtomicFile {
                target: target.to_path_buf(),
                temp: None,
                writer: Some(BufWriter::with_capacity(1 << 20, f)),
            });
        }
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| {
                Error::invalid("output", format!("{} has no file name", target.display()))
            })?;
        static SEQ: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let seq = SEQ.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let temp = dir.join(format!(".{name}.{}-{seq}.tmp", std::process::id()));
        let f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temp)
            .map_err(|e| Error::io(target, e))?;
        Ok(AtomicFile {
            target: target.to_path_buf(),
            temp: Some(temp),
            writer: Some(BufWriter::with_capacity(1 << 20, f)),
        })
    }

    /// The target path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// The writer (buffered).
    pub fn writer(&mut self) -> &mut BufWriter<File> {
        self.writer
            .as_mut()
            .expect("the writer is present until commit")
    }

    /// Flushes, syncs and renames the file to its target; any failure is reported
    /// and leaves the target as it was.
    pub fn commit(mut self) -> Result<()> {
        let target = self.target.clone();
        let Some(w) = self.writer.take() else {
            return Ok(());
        };
        let f = w
            .into_inner()
            .map_err(|e| Error::io(&target, e.into_error()))?;
        match &self.temp {
            None => {
                // A device or FIFO: fsync is not meaningful (EINVAL) and not an error.
                match f.sync_all() {
                    Err(e) if e.raw_os_error() != Some(libc_einval()) => {
                        return Err(Error::io(&target, e));
                    }
                    _ => {}
                }
                Ok(())
            }
            Some(temp) => {
                f.sync_all().map_err(|e| Error::io(&target, e))?;
                drop(f);
                std::fs::rename(temp, &target).map_err(|e| Error::io(&target, e))?;
                self.temp = None;
                Ok(())
            }
        }
    }
}

/// EINVAL on Linux and the BSDs.
fn libc_einval() -> i32 {
    22
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some(temp) = self.temp.take() {
            self.writer.take();
            let _ = std::fs::remove_file(temp);
        }
    }
}

/// Writes `target` atomically with `fill`; errors of `fill` (io) name the target.
pub fn write_atomic(
    target: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    let mut f = AtomicFile::create(target)?;
    fill(f.writer()).map_err(|e| Error::io(target, e))?;
    f.commit()
}

/// Saves an RGBA image as PNG, atomically.
pub fn save_png(image: &image::RgbaImage, target: &Path) -> Result<()> {
    use image::ImageEncoder;
    let mut f = AtomicFile::create(target)?;
    image::codecs::png::PngEncoder::new(f.writer())
        .write_image(
            image.as_raw(),
            image.width(),
            image.height(),
            image::ExtendedColorType::Rgba8,
        )
        .map_err(|e| match e {
            image::ImageError::IoError(e) => Error::io(target, e),
            other => Error::invalid("png", format!("{}: {other}", target.display())),
        })?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_keeps_the_old_file_and_no_temp() {
        let dir = std::env::temp_dir().join(format!("sv-output-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let target = dir.join("out.txt");
        std::fs::write(&target, b"old").unwrap();
        let e = write_atomic(&target, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("disk full"), "{e}");
        assert_eq!(std::fs::read(&target).unwrap(), b"old");
        write_atomic(&target, |w| w.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "temporary files left: {left:?}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn dev_full_is_an_error() {
        let e = write_atomic(Path::new("/dev/full"), |w| w.write_all(&[0u8; 4096]));
        assert!(e.is_err(), "writing /dev/full must fail");
    }
}
