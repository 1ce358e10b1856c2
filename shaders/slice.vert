#version 450
// Slice polygons: world position to clip space, atlas coordinate passed through.

#include "slice_common.glsl"

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec3 in_texcoord;

layout(location = 0) out vec3 v_texcoord;

void main() {
    v_texcoord = in_texcoord;
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
