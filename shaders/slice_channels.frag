#version 450
// One slice sample of a stack of 2-4 channels (core::channels): the atlas holds one
// component per channel (RG or RGBA, a padded 4th unused for three channels), the
// colormap one row per channel over a common value domain. Channels add as
// densities: w_c = -tau_c * spacing / d0 (log2 units), W = sum w_c,
// alpha' = 1 - 2^-W, colour = alpha' * sum(rgb_c w_c) / W. With one channel this is
// slice.frag's result. Blending is ONE, ONE_MINUS_SRC_ALPHA.

#include "slice_common.glsl"

layout(set = 0, binding = 0) uniform sampler3D atlas;
layout(set = 0, binding = 1) uniform sampler2D colormap;

layout(location = 0) in vec3 v_texcoord;

layout(location = 0) out vec4 out_color;

void main() {
    vec4 t = texture(atlas, v_texcoord);
    int channels = int(pc.colormap.w);
    float w_sum = 0.0;
    vec3 rgb = vec3(0.0);
    for (int c = 0; c < channels; c++) {
        vec4 e = channel_entry(colormap, t[c], c, channels);
        float w = -e.a * pc.colormap.z * pc.colormap.y;
        w_sum += w;
        rgb += e.rgb * w;
    }
    // Transparent in every channel: nothing to blend (as slice.frag).
    if (w_sum <= 0.0) {
        discard;
    }
    float a = 1.0 - exp2(-w_sum);
    out_color = vec4(rgb * (a / w_sum), a);
}
