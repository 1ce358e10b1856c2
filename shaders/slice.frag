#version 450
// One slice sample: atlas texel -> data value -> colormap entry, premultiplied out.
// The colormap holds colour and log-transmittance tau = log2(1 - alpha) (times
// pc.colormap.z from the texel); the opacity is corrected here for the slice spacing,
// alpha' = 1 - (1 - alpha)^(spacing / d0) = 1 - 2^(tau * spacing / d0) (exponent in
// pc.colormap.y), so a new view direction changes a push constant, not the colormap.
// Blending is ONE, ONE_MINUS_SRC_ALPHA. With shading on, the colour (not the opacity)
// is lit by the headlight from the gradient (shade_headlight, slice_common.glsl).

#include "slice_common.glsl"

layout(set = 0, binding = 0) uniform sampler3D atlas;
layout(set = 0, binding = 1) uniform sampler1D colormap;

layout(location = 0) in vec3 v_texcoord;
layout(location = 1) in vec3 v_light;

layout(location = 0) out vec4 out_color;

void main() {
    float t = texture(atlas, v_texcoord).r;
    float value = pc.value_map.x * t + pc.value_map.y;
    float x = clamp((value - pc.value_map.z) * pc.value_map.w, 0.0, 1.0);
    // Entry i sits at the centre of texel i, so linear filtering interpolates between
    // neighbouring entries and nearest filtering picks round(x * (N - 1)).
    float n = pc.colormap.x;
    vec4 c = texture(colormap, (x * (n - 1.0) + 0.5) / n);
    float tau = c.a * pc.colormap.z;
    // A transparent sample adds nothing under ONE, ONE_MINUS_SRC_ALPHA: skip the exp2
    // and the blend (most fragments of sparse data; the picture is the same).
    if (tau >= 0.0) {
        discard;
    }
    float a = 1.0 - exp2(tau * pc.colormap.y);
    vec3 rgb = c.rgb;
    if (shade_on()) {
        rgb = shade_headlight(rgb, atlas_gradient(atlas, v_texcoord), v_light);
    }
    out_color = vec4(rgb * a, a);
}
