//! Figures: shared set-up for the PNG, SVG and GIF outputs (plotters, no system libraries).

pub mod policy;

use std::sync::Once;

/// The font family name every figure uses.
pub const FONT: &str = "sans-serif";

/// Register the embedded font with plotters once per process; call before drawing text.
pub fn init_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled into the binary, so registration can only fail on a malformed
        // font file, which would be a build defect, not a user error.
        let _ = plotters::style::register_font(
            FONT,
            plotters::style::FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
        let _ = plotters::style::register_font(
            FONT,
            plotters::style::FontStyle::Bold,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}
pub mod hopper;
