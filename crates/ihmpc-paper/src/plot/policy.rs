//! Policy maps like the paper's Fig. 3: heat maps of the control `u` over the state grid, one
//! panel per policy (MDP, linear feedback, IHMPC with horizons 2 and 12), a shared colour
//! scale with a colour bar, and limit cycles drawn over every panel.

use crate::mdp::Grid2;
use ihmpc::error::{Error, Result};
use ihmpc::model::Vector;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// A limit cycle drawn over every panel.
#[derive(Clone, Copy, Debug)]
pub struct CycleOverlay<'a> {
    /// Legend label.
    pub label: &'a str,
    /// The cycle's states (closed: the last connects to the first).
    pub states: &'a [Vector<2>],
    /// Line colour.
    pub color: RGBColor,
    /// Line width in pixels.
    pub width: u32,
}

/// Number of colour levels of the heat maps.
const LEVELS: usize = 128;

/// The diverging colour map (blue for negative, white at the middle, red for positive) at
/// `t` in `[0, 1]`.
pub fn colormap(t: f64) -> RGBColor {
    const ANCHORS: [(f64, [f64; 3]); 5] = [
        (0.0, [33.0, 102.0, 172.0]),
        (0.25, [103.0, 169.0, 207.0]),
        (0.5, [247.0, 247.0, 247.0]),
        (0.75, [239.0, 138.0, 98.0]),
        (1.0, [178.0, 24.0, 43.0]),
    ];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.5 };
    for w in ANCHORS.windows(2) {
        let ((t0, c0), (t1, c1)) = (w[0], w[1]);
        if t <= t1 {
            let a = (t - t0) / (t1 - t0);
            let m = |k: usize| (c0[k] + a * (c1[k] - c0[k])).round() as u8;
            return RGBColor(m(0), m(1), m(2));
        }
    }
    RGBColor(178, 24, 43)
}

fn level(u: f64, range: (f64, f64)) -> usize {
    if !u.is_finite() {
        return usize::MAX;
    }
    let t = ((u - range.0) / (range.1 - range.0)).clamp(0.0, 1.0);
    ((t * LEVELS as f64) as usize).min(LEVELS - 1)
}

fn level_color(k: usize) -> RGBColor {
    if k == usize::MAX {
        return RGBColor(128, 128, 128);
    }
    colormap((k as f64 + 0.5) / LEVELS as f64)
}

fn plot_err(e: impl std::fmt::Display) -> Error {
    Error::invalid("figure", e.to_string())
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    grid: &Grid2,
    panels: &[(&str, &[f64])],
    cycles: &[CycleOverlay<'_>],
    range: (f64, f64),
) -> Result<()> {
    let font = super::FONT;
    root.fill(&WHITE).map_err(plot_err)?;
    let (w, _) = root.dim_in_pixel();
    let (main, bar) = root.split_horizontally(w.saturating_sub(110));
    let cols = panels.len().clamp(1, 2);
    let rows = panels.len().div_ceil(2).max(1);
    let areas = main.split_evenly((rows, cols));
    let d = grid.spacing();
    let (x0, x1) = (grid.min[0], grid.max[0]);
    let (y0, y1) = (grid.min[1], grid.max[1]);
    for (p, (title, values)) in panels.iter().enumerate() {
        let area = &areas[p];
        let mut chart = ChartBuilder::on(area)
            .caption(*title, (font, 26))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(58)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("position x1")
            .y_desc("velocity x2")
            .label_style((font, 16))
            .axis_desc_style((font, 19))
            .draw()
            .map_err(plot_err)?;
        // Cells centred on the nodes, merged into runs of equal colour level along x1.
        let mut rects = Vec::new();
        for j in 0..grid.n[1] {
            let yc = grid.min[1] + j as f64 * d[1];
            let (ya, yb) = ((yc - 0.5 * d[1]).max(y0), (yc + 0.5 * d[1]).min(y1));
            let mut i = 0;
            while i < grid.n[0] {
                let k = level(values[grid.index(i, j)], range);
                let mut e = i + 1;
                while e < grid.n[0] && level(values[grid.index(e, j)], range) == k {
                    e += 1;
                }
                let xa = (grid.min[0] + (i as f64 - 0.5) * d[0]).max(x0);
                let xb = (grid.min[0] + (e as f64 - 0.5) * d[0]).min(x1);
                rects.push(Rectangle::new([(xa, ya), (xb, yb)], level_color(k).filled()));
                i = e;
            }
        }
        chart.draw_series(rects).map_err(plot_err)?;
        for c in cycles {
            if c.states.is_empty() {
                continue;
            }
            let pts: Vec<(f64, f64)> = c
                .states
                .iter()
                .chain(c.states.first())
                .map(|x| (x[0].clamp(x0, x1), x[1].clamp(y0, y1)))
                .collect();
            let (color, width) = (c.color, c.width);
            let s = chart
                .draw_series(LineSeries::new(pts, color.stroke_width(width)))
                .map_err(plot_err)?;
            if p == 0 {
                s.label(c.label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(width))
                });
            }
        }
        if p == 0 && !cycles.is_empty() {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((font, 15))
                .draw()
                .map_err(plot_err)?;
        }
    }
    // Colour bar.
    let mut cb = ChartBuilder::on(&bar)
        .margin_top(60)
        .margin_bottom(70)
        .margin_right(8)
        .y_label_area_size(52)
        .caption("u", (font, 24))
        .build_cartesian_2d(0.0..1.0, range.0..range.1)
        .map_err(plot_err)?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .label_style((font, 16))
        .draw()
        .map_err(plot_err)?;
    let du = (range.1 - range.0) / LEVELS as f64;
    cb.draw_series((0..LEVELS).map(|k| {
        let a = range.0 + k as f64 * du;
        Rectangle::new([(0.0, a), (1.0, a + du)], level_color(k).filled())
    }))
    .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

/// Draw the policy panels to `png` and `svg` (either may be `None`).
///
/// `panels` are `(title, values)` pairs with one control per node of `grid` (flat index, see
/// [`Grid2`]); they share the colour scale `range = (u_min, u_max)` (values outside it are
/// clipped, non-finite ones drawn grey). Panels are laid out two per row. Files are written
/// atomically.
pub fn draw_policy_panels(
    png: Option<&Path>,
    svg: Option<&Path>,
    grid: &Grid2,
    panels: &[(&str, &[f64])],
    cycles: &[CycleOverlay<'_>],
    range: (f64, f64),
) -> Result<()> {
    if panels.is_empty() {
        return Err(Error::invalid("panels", "at least one panel is needed"));
    }
    for (title, v) in panels {
        if v.len() != grid.len() {
            return Err(Error::Dimension {
                field: format!("panel `{title}`"),
                expected: grid.len(),
                got: v.len(),
            });
        }
    }
    if !(range.0.is_finite() && range.1.is_finite() && range.0 < range.1) {
        return Err(Error::invalid(
            "range",
            format!("need finite min < max, got {range:?}"),
        ));
    }
    super::init_fonts();
    let rows = panels.len().div_ceil(2) as u32;
    let cols = panels.len().min(2) as u32;
    let size = (cols * 560 + 110, rows * 520);
    if let Some(path) = png {
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(|e| Error::Io {
            path: dir.display().to_string(),
            source: e,
        })?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = dir.join(format!(".{name}.tmp{}.png", std::process::id()));
        {
            let root = BitMapBackend::new(&tmp, size).into_drawing_area();
            draw(root, grid, panels, cycles, range)?;
        }
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::Io {
                path: path.display().to_string(),
                source: e,
            }
        })?;
    }
    if let Some(path) = svg {
        let mut s = String::new();
        {
            let root = SVGBackend::with_string(&mut s, size).into_drawing_area();
            draw(root, grid, panels, cycles, range)?;
        }
        ihmpc::io::write_atomic(path, s.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormap_ends_and_middle() {
        assert_eq!(colormap(0.0), RGBColor(33, 102, 172));
        assert_eq!(colormap(0.5), RGBColor(247, 247, 247));
        assert_eq!(colormap(1.0), RGBColor(178, 24, 43));
        assert_eq!(level(-10.0, (-1.0, 1.0)), 0);
        assert_eq!(level(10.0, (-1.0, 1.0)), LEVELS - 1);
    }

    #[test]
    fn rejects_mismatched_panels() {
        let g = Grid2::new([0.0, 0.0], [1.0, 1.0], [3, 3]).unwrap();
        let v = vec![0.0; 8];
        let r = draw_policy_panels(None, None, &g, &[("a", &v)], &[], (-1.0, 1.0));
        assert!(r.is_err());
    }
}
