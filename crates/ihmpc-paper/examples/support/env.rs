//! Environment parsing shared by the examples.

use anyhow::Context;

/// The comma-separated list in environment variable `name`, or `default` without it.
pub fn env_list<T>(name: &str, default: Vec<T>) -> anyhow::Result<Vec<T>>
where
    T: std::str::FromStr,
    T::Err: std::error::Error + Send + Sync + 'static,
{
    match std::env::var(name) {
        Ok(s) => s
            .split(',')
            .map(|x| x.trim().parse::<T>())
            .collect::<Result<_, _>>()
            .context(name.to_string()),
        Err(_) => Ok(default),
    }
}
