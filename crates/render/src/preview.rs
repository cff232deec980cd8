//! Turntable previews.
