//! Hopper figures: a filmstrip of poses (PNG and SVG, like the paper's Figs. 1, 4 and 5) and an
//! animated GIF, drawn from a [`crate::systems::hopper::Trajectory`].

use crate::systems::hopper::{Hopper, NX};
use ihmpc::error::{Error, Result};
use ihmpc::model::Vector;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Pixels per metre in every figure.
const SCALE: f64 = 220.0;
/// Smallest panel size (m): width and height of the world window around each pose.
const PANEL_W: f64 = 1.0;
const PANEL_H: f64 = 1.2;
/// Ground drawn this far below the panel's bottom edge margin (m).
const GROUND_MARGIN: f64 = 0.12;

const SEGMENT_COLOURS: [RGBColor; 3] = [
    RGBColor(38, 70, 128),
    RGBColor(52, 120, 178),
    RGBColor(112, 170, 214),
];
const GROUND: RGBColor = RGBColor(90, 90, 90);

fn draw_err<E: std::fmt::Debug>(e: E) -> Error {
    Error::Solver {
        solver: "plot",
        reason: format!("{e:?}"),
    }
}

/// Draw one pose in a panel whose world window is centred horizontally at `cx`.
fn draw_pose<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    hopper: &Hopper,
    x: &Vector<NX>,
    cx: f64,
    label: &str,
) -> Result<()> {
    let (w, h) = area.dim_in_pixel();
    let to_px = |p: [f64; 2]| -> (f64, f64) {
        let px = w as f64 / 2.0 + (p[0] - cx) * SCALE;
        let py = h as f64 - (p[1] + GROUND_MARGIN) * SCALE;
        (px, py)
    };
    let ground_y = to_px([0.0, 0.0]).1 as i32;
    area.draw(&Rectangle::new(
        [(0, ground_y), (w as i32, h as i32)],
        RGBColor(232, 228, 220).filled(),
    ))
    .map_err(draw_err)?;
    area.draw(&PathElement::new(
        vec![(0, ground_y), (w as i32, ground_y)],
        GROUND.stroke_width(2),
    ))
    .map_err(draw_err)?;
    // Hatching below the ground line, fixed to the world so that motion shows.
    let mut gx = -((cx * SCALE) as i32).rem_euclid(14);
    while gx < w as i32 {
        area.draw(&PathElement::new(
            vec![(gx, ground_y + 12), (gx + 10, ground_y + 2)],
            GROUND.mix(0.6).stroke_width(1),
        ))
        .map_err(draw_err)?;
        gx += 14;
    }
    let pts = hopper.points(x);
    for (k, seg) in hopper.segments().iter().enumerate() {
        let a = to_px(pts[k]);
        let b = to_px(pts[k + 1]);
        let r = seg.radius * SCALE;
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = dx.hypot(dy).max(1e-9);
        let (nx, ny) = (-dy / len * r, dx / len * r);
        let style = SEGMENT_COLOURS[k].filled();
        let poly = vec![
            ((a.0 + nx) as i32, (a.1 + ny) as i32),
            ((b.0 + nx) as i32, (b.1 + ny) as i32),
            ((b.0 - nx) as i32, (b.1 - ny) as i32),
            ((a.0 - nx) as i32, (a.1 - ny) as i32),
        ];
        area.draw(&Polygon::new(poly, style)).map_err(draw_err)?;
        for c in [a, b] {
            area.draw(&Circle::new((c.0 as i32, c.1 as i32), r as i32, style))
                .map_err(draw_err)?;
        }
    }
    // Joints and the centre of mass.
    for p in &pts[1..3] {
        let c = to_px(*p);
        area.draw(&Circle::new((c.0 as i32, c.1 as i32), 4, WHITE.filled()))
            .map_err(draw_err)?;
    }
    let (com, _) = hopper.com(x);
    let c = to_px(com);
    area.draw(&Circle::new(
        (c.0 as i32, c.1 as i32),
        6,
        RGBColor(200, 60, 40).filled(),
    ))
    .map_err(draw_err)?;
    area.draw(&Circle::new((c.0 as i32, c.1 as i32), 6, WHITE.stroke_width(1)))
        .map_err(draw_err)?;
    super::init_fonts();
    area.draw(&Text::new(
        label.to_string(),
        (8, 6),
        (super::FONT, 22).into_font().color(&BLACK),
    ))
    .map_err(draw_err)?;
    Ok(())
}

/// Panel size in pixels that holds every pose of `states` centred on its centre of mass.
fn panel_size<'a>(hopper: &Hopper, states: impl Iterator<Item = &'a Vector<NX>>) -> (u32, u32) {
    let rmax = hopper.segments().iter().map(|s| s.radius).fold(0.0, f64::max);
    let (mut half_w, mut top) = (0.5 * PANEL_W, PANEL_H - GROUND_MARGIN - 0.1);
    for x in states {
        let (com, _) = hopper.com(x);
        for p in hopper.points(x) {
            half_w = half_w.max((p[0] - com[0]).abs() + rmax + 0.08);
            top = top.max(p[1] + rmax + 0.1);
        }
    }
    // Keep absurd states (far above the ground) from producing huge images.
    let top = top.min(6.0);
    let half_w = half_w.min(3.0);
    (
        (2.0 * half_w * SCALE) as u32,
        ((top + GROUND_MARGIN) * SCALE) as u32,
    )
}

/// Indices of `n` frames spread evenly over `len` states (first and last included; one frame:
/// the first state; every state if there are no more than `n`).
pub fn frame_indices(len: usize, n: usize) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    if n < 2 {
        return (0..n).collect();
    }
    (0..n).map(|i| (i * (len - 1) + (n - 1) / 2) / (n - 1)).collect()
}

fn filmstrip<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    hopper: &Hopper,
    states: &[Vector<NX>],
    frames: &[usize],
    dt: f64,
) -> Result<()> {
    root.fill(&WHITE).map_err(draw_err)?;
    let panels = root.split_evenly((1, frames.len()));
    for (panel, &i) in panels.iter().zip(frames) {
        let (com, _) = hopper.com(&states[i]);
        draw_pose(
            panel,
            hopper,
            &states[i],
            com[0],
            &format!("t = {:.2} s", i as f64 * dt),
        )?;
        let (w, h) = panel.dim_in_pixel();
        panel
            .draw(&PathElement::new(
                vec![(w as i32 - 1, 0), (w as i32 - 1, h as i32)],
                RGBColor(200, 200, 200).stroke_width(1),
            ))
            .map_err(draw_err)?;
    }
    root.present().map_err(draw_err)?;
    Ok(())
}

/// One frame of an animation: the pose `x` on a white background, the camera following the
/// centre of mass, `label` in the top left corner.
fn frame<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    hopper: &Hopper,
    x: &Vector<NX>,
    label: &str,
) -> Result<()> {
    area.fill(&WHITE).map_err(draw_err)?;
    let (com, _) = hopper.com(x);
    draw_pose(area, hopper, x, com[0], label)
}

/// Largest width or height (pixels) of a frame drawn by [`render_frame`].
pub const MAX_FRAME_PIXELS: u32 = 4096;

/// One frame of the animations of [`draw_trajectory`] (the pose `x`, the camera following its
/// centre of mass, `label` in the top left corner) drawn in memory: `width * height` pixels,
/// row by row from the top, 3 bytes (red, green, blue) each.
pub fn render_frame(
    hopper: &Hopper,
    x: &Vector<NX>,
    label: &str,
    width: u32,
    height: u32,
) -> Result<Vec<u8>> {
    for (name, v) in [("width", width), ("height", height)] {
        if v == 0 || v > MAX_FRAME_PIXELS {
            return Err(Error::invalid(
                name,
                format!("must be between 1 and {MAX_FRAME_PIXELS} pixels, got {v}"),
            ));
        }
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(format!("state[{i}]"), "must be finite"));
    }
    super::init_fonts();
    let mut buffer = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        frame(&root, hopper, x, label)?;
        root.present().map_err(draw_err)?;
    }
    Ok(buffer)
}

/// A temporary name beside `path` keeping its extension (the encoder is chosen by it).
fn temp_beside(path: &Path) -> PathBuf {
    let part = |s: Option<&std::ffi::OsStr>| s.map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let (stem, ext) = (part(path.file_stem()), part(path.extension()));
    path.with_file_name(format!(".{stem}.tmp{}.{ext}", std::process::id()))
}

fn rename_into_place(tmp: &Path, path: &Path) -> Result<()> {
    std::fs::rename(tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(tmp);
        Error::Io {
            path: path.display().to_string(),
            source: e,
        }
    })
}

/// The files written by [`draw_trajectory`].
#[derive(Clone, Debug)]
pub struct HopperFigures {
    /// Filmstrip, raster.
    pub png: PathBuf,
    /// Filmstrip, vector.
    pub svg: PathBuf,
    /// Animation.
    pub gif: PathBuf,
}

/// Write `filmstrip.png`, `filmstrip.svg` (`frames` poses side by side, each panel centred on
/// its centre of mass) and `animation.gif` (every `gif_stride`-th state, world-fixed camera
/// following the centre of mass) into `out`, each atomically.
pub fn draw_trajectory(
    hopper: &Hopper,
    states: &[Vector<NX>],
    dt: f64,
    out: &Path,
    frames: usize,
    gif_stride: usize,
) -> Result<HopperFigures> {
    if states.is_empty() {
        return Err(Error::invalid("states", "nothing to draw"));
    }
    if frames == 0 {
        return Err(Error::invalid("frames", "must be at least 1"));
    }
    if gif_stride == 0 {
        return Err(Error::invalid("gif_stride", "must be at least 1"));
    }
    std::fs::create_dir_all(out).map_err(|e| Error::Io {
        path: out.display().to_string(),
        source: e,
    })?;
    super::init_fonts();
    let idx = frame_indices(states.len(), frames);
    let (pw, ph) = panel_size(hopper, idx.iter().map(|&i| &states[i]));
    let size = (pw * idx.len() as u32, ph);

    let png = out.join("filmstrip.png");
    let tmp = temp_beside(&png);
    {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        filmstrip(&root, hopper, states, &idx, dt)?;
    }
    rename_into_place(&tmp, &png)?;

    let svg = out.join("filmstrip.svg");
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        filmstrip(&root, hopper, states, &idx, dt)?;
    }
    ihmpc::io::write_atomic(&svg, text.as_bytes())?;

    let gif = out.join("animation.gif");
    let tmp = temp_beside(&gif);
    let (pw, ph) = panel_size(hopper, states.iter());
    {
        let stride = gif_stride;
        let delay = ((dt * stride as f64) * 1000.0).round().max(10.0) as u32;
        let root = BitMapBackend::gif(&tmp, (pw * 2, ph), delay)
            .map_err(draw_err)?
            .into_drawing_area();
        for i in (0..states.len()).step_by(stride) {
            frame(&root, hopper, &states[i], &format!("t = {:.2} s", i as f64 * dt))?;
            root.present().map_err(draw_err)?;
        }
    }
    rename_into_place(&tmp, &gif)?;
    Ok(HopperFigures { png, svg, gif })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_indices_give_as_many_frames_as_asked() {
        assert_eq!(frame_indices(100, 1), vec![0]);
        assert_eq!(frame_indices(100, 2), vec![0, 99]);
        assert_eq!(frame_indices(100, 0), Vec::<usize>::new());
        assert_eq!(frame_indices(3, 8), vec![0, 1, 2]);
        assert_eq!(frame_indices(100, 8).len(), 8);
    }

    #[test]
    fn a_frame_in_memory_shows_the_hopper_and_refuses_bad_sizes() {
        let h = Hopper::paper();
        let mut x = Vector::<NX>::zeros();
        x[1] = 0.07;
        let (w, ht) = (200, 300);
        let rgb = render_frame(&h, &x, "t = 0", w, ht).unwrap();
        assert_eq!(rgb.len(), (w * ht * 3) as usize);
        // The foot's colour is drawn, and white is the background.
        let px = |i: usize| [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]];
        let colours: Vec<[u8; 3]> = (0..(w * ht) as usize).map(px).collect();
        let foot = SEGMENT_COLOURS[0];
        assert!(colours.contains(&[foot.0, foot.1, foot.2]));
        assert!(colours.contains(&[255, 255, 255]));
        for (w, ht, what) in [(0, 10, "width"), (10, MAX_FRAME_PIXELS + 1, "height")] {
            let e = render_frame(&h, &x, "", w, ht).unwrap_err().to_string();
            assert!(e.contains(what), "{e}");
        }
        x[3] = f64::NAN;
        let e = render_frame(&h, &x, "", 10, 10).unwrap_err().to_string();
        assert!(e.contains("state[3]"), "{e}");
    }

    #[test]
    fn a_gif_stride_of_zero_is_refused() {
        let h = Hopper::paper();
        let dir = std::env::temp_dir().join(format!("ihmpc-plot-{}", std::process::id()));
        let e = draw_trajectory(&h, &[Vector::<NX>::zeros(); 3], 0.02, &dir, 1, 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("gif_stride"), "{e}");
        assert!(!dir.join("animation.gif").exists());
    }
}
