//! [`Image`]s to PNG bytes (one image) or APNG bytes (an animation), with the `png` crate.
//!
//! Deterministic: fixed compression level and filter, no time or text chunks, so the same
//! images give the same bytes. Decoders without APNG support show the first frame.

use super::Image;

/// Why images could not be encoded.
#[derive(Debug)]
pub enum EncodeError {
    /// No frame, or frames of different sizes.
    Frames(String),
    /// The encoder refused (names what it said).
    Png(png::EncodingError),
}

impl std::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EncodeError::Frames(m) => f.write_str(m),
            EncodeError::Png(e) => write!(f, "PNG encoder: {e}"),
        }
    }
}

impl std::error::Error for EncodeError {}

impl From<png::EncodingError> for EncodeError {
    fn from(e: png::EncodingError) -> Self {
        EncodeError::Png(e)
    }
}

fn encoder(out: &mut Vec<u8>, w: u32, h: u32) -> png::Encoder<'_, &mut Vec<u8>> {
    let mut e = png::Encoder::new(out, w, h);
    e.set_color(png::ColorType::Rgb);
    e.set_depth(png::BitDepth::Eight);
    e.set_compression(png::Compression::High);
    e.set_filter(png::Filter::Adaptive);
    e
}

/// One image as PNG.
pub fn encode_png(img: &Image) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::new();
    {
        let mut w = encoder(&mut out, img.width, img.height).write_header()?;
        w.write_image_data(&img.rgb)?;
        w.finish()?;
    }
    Ok(out)
}

/// Frames as an APNG that loops forever, each shown for `delay_num / delay_den` seconds.
pub fn encode_apng(
    frames: &[Image],
    delay_num: u16,
    delay_den: u16,
) -> Result<Vec<u8>, EncodeError> {
    let Some(first) = frames.first() else {
        return Err(EncodeError::Frames(
            "an animation needs at least one frame".into(),
        ));
    };
    if let Some(f) = frames
        .iter()
        .find(|f| (f.width, f.height) != (first.width, first.height))
    {
        return Err(EncodeError::Frames(format!(
            "animation frames differ in size: {}x{} and {}x{}",
            first.width, first.height, f.width, f.height
        )));
    }
    let n = u32::try_from(frames.len())
        .map_err(|_| EncodeError::Frames("too many animation frames".into()))?;
    let mut out = Vec::new();
    {
        let mut e = encoder(&mut out, first.width, first.height);
        e.set_animated(n, 0)?;
        e.set_frame_delay(delay_num, delay_den.max(1))?;
        let mut w = e.write_header()?;
        for f in frames {
            w.write_image_data(&f.rgb)?;
        }
        w.finish()?;
    }
    Ok(out)
}
