// Shared between slice.vert and slice.frag: the push-constant block (128 bytes, the
// Vulkan minimum of maxPushConstantsSize, which lavapipe has).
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
    // Headlight shading (`ShadePush` in src/gpu/pipeline.rs), half floats in pairs
    // (packHalf2x16) to fit the 128 bytes: shade[0] and shade[1].x hold the rows of
    // normal_from_voxel (scaled to a largest entry of 1) N00 N01 | N02 N10 | N11 N12 |
    // N20 N21 | N22 ambient; shade[1].y diffuse specular; shade[1].z the shininess (a
    // float's bits); shade[1].w 1 when shading is on, 0 off.
    uvec4 shade[2];
} pc;

// False in the composite pipeline drawn without shading: llvmpipe runs both sides of a
// branch on a uniform, so the lighting code (six more atlas fetches) cost every
// fragment 3.5x its unshaded price even with the flag off. `SlicePipeline` makes the
// shaded variant with true.
layout(constant_id = 0) const bool SHADING = true;

bool shade_on() {
    return SHADING && pc.shade[1].w != 0u;
}

// The headlight direction at world position p, up to length and sign: the eye is the
// point whose clip x, y and w vanish, h = inverse(view_proj) * (0, 0, 1, 0) (w = 0 for an
// orthographic camera: then h is the view direction). Affine in p, so interpolating it
// across a polygon is exact.
vec3 headlight_vector(vec3 p) {
    vec4 h = inverse(pc.view_proj) * vec4(0.0, 0.0, 1.0, 0.0);
    return h.xyz - h.w * p;
}

// Index-space gradient of the atlas' normalised value at texture coordinate tc, by
// central differences one texel apart (the ghost margin keeps them inside the brick).
vec3 atlas_gradient(sampler3D atlas, vec3 tc) {
    vec3 d = 1.0 / vec3(textureSize(atlas, 0));
    return 0.5 * vec3(
        texture(atlas, tc + vec3(d.x, 0.0, 0.0)).r - texture(atlas, tc - vec3(d.x, 0.0, 0.0)).r,
        texture(atlas, tc + vec3(0.0, d.y, 0.0)).r - texture(atlas, tc - vec3(0.0, d.y, 0.0)).r,
        texture(atlas, tc + vec3(0.0, 0.0, d.z)).r - texture(atlas, tc - vec3(0.0, 0.0, d.z)).r);
}

// Two-sided Blinn-Phong with the light at the eye (h = l = v), src/core/shade.rs:
// d = |n.l|, rgb' = min(rgb (ka + kd d) + ks d^shininess, 1); a gradient of length at
// most 1e-6 (ZERO_GRADIENT) gives n = 0: ambient only, no NaN.
vec3 shade_headlight(vec3 rgb, vec3 g, vec3 l) {
    vec2 a = unpackHalf2x16(pc.shade[0].x);
    vec2 b = unpackHalf2x16(pc.shade[0].y);
    vec2 c = unpackHalf2x16(pc.shade[0].z);
    vec2 e = unpackHalf2x16(pc.shade[0].w);
    vec2 f = unpackHalf2x16(pc.shade[1].x);
    vec2 k = unpackHalf2x16(pc.shade[1].y);
    float shininess = uintBitsToFloat(pc.shade[1].z);
    float ambient = f.y;
    float d = 0.0;
    if (length(g) > 1e-6) {
        vec3 w = vec3(dot(vec3(a.x, a.y, b.x), g), dot(vec3(b.y, c.x, c.y), g),
                      dot(vec3(e.x, e.y, f.x), g));
        float wl = length(w) * length(l);
        d = wl > 0.0 ? min(abs(dot(w, l)) / wl, 1.0) : 0.0;
    }
    float spec = d > 0.0 ? k.y * pow(d, shininess) : 0.0;
    return min(rgb * (ambient + k.x * d) + spec, vec3(1.0));
}

// Channel c's colormap entry (straight rgb, texel alpha) for atlas component t of a
// stack (slice_channels.frag): row c of a `channels`-row colormap, entry i at the
// centre of texel i (as slice.frag's 1-D lookup).
vec4 channel_entry(sampler2D cm, float t, int c, int channels) {
    float value = pc.value_map.x * t + pc.value_map.y;
    float x = clamp((value - pc.value_map.z) * pc.value_map.w, 0.0, 1.0);
    float n = pc.colormap.x;
    return texture(cm, vec2((x * (n - 1.0) + 0.5) / n, (float(c) + 0.5) / float(channels)));
}
