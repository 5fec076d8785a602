//! Experiments of the paper's §VII, written as users of the library.

pub mod hopper;
pub mod hopper_pipeline;
pub mod hopper_trials;
pub mod point2d;

/// A progress bar in the style shared by the experiments (hidden when `show` is false).
pub fn progress_bar(show: bool, len: u64, msg: &str) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{msg:<28} [{bar:40}] {pos}/{len} {elapsed_precise}")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_message(msg.to_string());
    pb
}
