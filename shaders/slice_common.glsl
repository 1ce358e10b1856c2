// Shared between slice.vert and slice.frag: the push-constant block (96 bytes).
// Must match `SlicePushConstants` in src/gpu/pipeline.rs.
layout(push_constant) uniform SlicePush {
    // World -> Vulkan clip space.
    mat4 view_proj;
    // x: texel -> value scale, y: texel -> value offset (value = x * t + y),
    // z: colormap domain low, w: 1 / (domain high - domain low).
    vec4 value_map;
    // x: colormap entries N; y: opacity exponent spacing / d0; z: texel alpha ->
    // log2(1 - alpha) scale; w: unused.
    vec4 colormap;
} pc;
