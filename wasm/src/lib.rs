//! visor-wasm: wasm-bindgen bindings of visor-core for the browser demo.
//!
//! Not implemented yet (issue 6): this crate deliberately exports nothing. It holds no algorithm
//! code of its own, by design: only `#[wasm_bindgen]` wrappers over visor-core will live here.
