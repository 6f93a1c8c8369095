//! Files the simulator writes for people: PNG snapshots and charts, GIF clips, JSON reports.
//! A leaf module with its own error type, so every writer names the file that failed.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode PNG {path}: {source}")]
    Png {
        path: PathBuf,
        source: png::EncodingError,
    },
    #[error("cannot encode GIF {path}: {source}")]
    Gif {
        path: PathBuf,
        source: gif::EncodingError,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
}

impl OutputError {
    /// `map_err` adapter for an I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> OutputError {
        let path = path.into();
        move |source| OutputError::Io { path, source }
    }
}

/// Writes an RGB image (`w x h`, row 0 = top) as a PNG file.
pub fn write_png(path: &Path, rgb: &[u8], w: usize, h: usize) -> Result<(), OutputError> {
    let file = std::fs::File::create(path).map_err(OutputError::io(path))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let png_err = |source| OutputError::Png {
        path: path.to_path_buf(),
        source,
    };
    enc.write_header()
        .map_err(png_err)?
        .write_image_data(rgb)
        .map_err(png_err)
}

/// Writes `value` as pretty JSON with a final newline.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), OutputError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| OutputError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text + "\n").map_err(OutputError::io(path))
}
