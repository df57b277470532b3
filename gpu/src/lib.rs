//! visor-gpu: the wgpu compute-shader implementation of visor-core's tensor `Backend`.
//!
//! Not implemented yet (issue 5): this crate deliberately exports nothing, so that no caller can
//! mistake it for a working backend. The workspace builds it so that its place in the crate graph
//! is fixed from the start.
