#version 450
// Slice polygons of a projection (MIP / minIP): slice.vert without the shading
// headlight output, which slice_value.frag does not consume.

#include "slice_common.glsl"

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec3 in_texcoord;

layout(location = 0) out vec3 v_texcoord;

void main() {
    v_texcoord = in_texcoord;
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
