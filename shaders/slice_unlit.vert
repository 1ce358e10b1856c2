#version 450
// Slice polygons without lighting: slice.vert minus the shading headlight output,
// for the fragment shaders that do not consume it (projections, slice_value.frag, and
// stacks, slice_channels.frag): an unconsumed output is a validation warning.

#include "slice_common.glsl"

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec3 in_texcoord;

layout(location = 0) out vec3 v_texcoord;

void main() {
    v_texcoord = in_texcoord;
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
