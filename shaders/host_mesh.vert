#version 450
// The embedding example's opaque mesh (a host's own pipeline, not the renderer's):
// world position to clip space with the same camera as the volume.

layout(push_constant) uniform MeshPush {
    mat4 view_proj;
    vec4 color;
} pc;

layout(location = 0) in vec3 in_position;

void main() {
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
