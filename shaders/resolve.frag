#version 450
// The projection's resolve: the pixel's extreme value (from the slices' MAX / MIN pass)
// through the colormap, rgb(v) * alpha(v) with alpha(v), no opacity correction; blended
// ONE, ONE_MINUS_SRC_ALPHA over what the host drew. Pixels no slice touched still hold
// the clear value (-FLT_MAX for MIP, +FLT_MAX for minIP) and are discarded.
// Must match `ResolvePushConstants` in src/gpu/pipeline.rs.

layout(push_constant) uniform ResolvePush {
    // z: colormap domain low, w: 1 / (domain high - domain low); x, y unused.
    vec4 value_map;
    // x: colormap entries N; z: texel alpha -> log2(1 - alpha) scale; y, w unused.
    vec4 colormap;
    // x, y: offset of the draw area in the target; z: +1 (MIP) or -1 (minIP).
    vec4 area;
} pc;

layout(set = 0, binding = 0) uniform sampler2D values;
layout(set = 0, binding = 1) uniform sampler1D colormap;

layout(location = 0) out vec4 out_color;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy - pc.area.xy);
    float v = texelFetch(values, p, 0).r;
    if (v * pc.area.z < -3.0e38) {
        discard;
    }
    float x = clamp((v - pc.value_map.z) * pc.value_map.w, 0.0, 1.0);
    float n = pc.colormap.x;
    vec4 c = texture(colormap, (x * (n - 1.0) + 0.5) / n);
    float a = 1.0 - exp2(c.a * pc.colormap.z);
    out_color = vec4(c.rgb * a, a);
}
