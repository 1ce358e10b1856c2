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

// Channel c's colormap entry (straight rgb, texel alpha) for atlas component t of a
// stack (slice_channels.frag): row c of a `channels`-row colormap, entry i at the
// centre of texel i (as slice.frag's 1-D lookup).
vec4 channel_entry(sampler2D cm, float t, int c, int channels) {
    float value = pc.value_map.x * t + pc.value_map.y;
    float x = clamp((value - pc.value_map.z) * pc.value_map.w, 0.0, 1.0);
    float n = pc.colormap.x;
    return texture(cm, vec2((x * (n - 1.0) + 0.5) / n, (float(c) + 0.5) / float(channels)));
}
