//! Reading and writing volumes and colormaps.

pub mod raw;
