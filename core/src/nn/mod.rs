//! Neural-network building blocks over a [`Backend`](crate::tensor::Backend).

mod linear;
mod mlp;

pub use linear::{Grads, StackedLinear};
pub use mlp::StackedMlp;
