#version 450
// One slice sample of a projection (MIP / minIP): the data value itself, written into a
// one-channel float target blended with MAX (MIN). The colormap is applied once per
// pixel afterwards (resolve.frag): blending colours with MAX is not the same unless
// the colormap is monotone (SPEC §12).

#include "slice_common.glsl"

layout(set = 0, binding = 0) uniform sampler3D atlas;

layout(location = 0) in vec3 v_texcoord;

layout(location = 0) out float out_value;

void main() {
    float t = texture(atlas, v_texcoord).r;
    out_value = pc.value_map.x * t + pc.value_map.y;
}
