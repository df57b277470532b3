// Shared by every kernel (prepended by the launcher): the parameter block and index helpers.
struct Params {
    u0: vec4<u32>,
    u1: vec4<u32>,
    f0: vec4<f32>,
};
@group(0) @binding(0) var<uniform> P: Params;

// Flat index of a 1-D launch (x may wrap into y for large launches).
fn flat(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}
