#version 450
// Slice polygons: world position to clip space, atlas coordinate passed through; with
// shading, the headlight vector too.

#include "slice_common.glsl"

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec3 in_texcoord;

layout(location = 0) out vec3 v_texcoord;
layout(location = 1) out vec3 v_light;

void main() {
    v_texcoord = in_texcoord;
    v_light = shade_on() ? headlight_vector(in_position) : vec3(0.0);
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
