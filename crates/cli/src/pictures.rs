//! PNG output: the bundled font for plot text and an atomic PNG writer.

use crate::CliError;

/// DejaVu Sans (Bitstream Vera licence, assets/fonts/DejaVu-LICENSE.txt): plot text without a
/// system font library.
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // a failure only loses the text of the plots
        let _ = plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT);
    });
}

/// Encodes an RGB8 buffer and writes it atomically (no partial file on failure).
pub fn write_png(path: &std::path::Path, rgb: &[u8], w: u32, h: u32) -> Result<(), CliError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?;
        wr.write_image_data(rgb).map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?;
    }
    sgnet_io::write_atomic(path, &out)?;
    Ok(())
}
