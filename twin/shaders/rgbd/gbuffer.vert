#version 450
// hrcell's RGB-D camera, vertex stage: each vertex in the camera's (OpenGL) frame, its normal, and the
// object's ids, for the one fragment pass (gbuffer.frag). SAPIEN reads the interface below by name.

layout(set = 0, binding = 0) uniform CameraBuffer {
  mat4 viewMatrix;
  mat4 projectionMatrix;
  mat4 viewMatrixInverse;
  mat4 projectionMatrixInverse;
  float width;
  float height;
} cameraBuffer;

layout(set = 1, binding = 0) uniform ObjectTransformBuffer {
  mat4 modelMatrix;
} objectTransformBuffer;

layout(set = 1, binding = 1) uniform ObjectDataBuffer {
  uvec4 segmentation;
  float transparency;
  int shadeFlat;
} objectDataBuffer;

layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec2 uv;
// Unused, but SAPIEN keeps one vertex layout for every camera of a process: that of its own shaders.
layout(location = 3) in vec3 tangent;
layout(location = 4) in vec3 bitangent;

layout(location = 0) out vec4 outPosition;
layout(location = 1) out vec2 outUV;
layout(location = 2) out flat uvec4 outSegmentation;
layout(location = 3) out vec3 outNormal;

void main() {
  mat4 modelView = cameraBuffer.viewMatrix * objectTransformBuffer.modelMatrix;
  outPosition = modelView * vec4(position, 1.0);
  gl_Position = cameraBuffer.projectionMatrix * outPosition;
  // A normal transforms by the inverse transpose of the linear part, which is its cofactor matrix over
  // its determinant: three cross products a vertex instead of a matrix inverse (the sign keeps
  // mirrored objects' normals outward).
  mat3 m = mat3(modelView);
  mat3 cofactor = mat3(cross(m[1], m[2]), cross(m[2], m[0]), cross(m[0], m[1]));
  outNormal = sign(dot(m[0], cofactor[0])) * normalize(cofactor * normal);
  outUV = uv;
  outSegmentation = objectDataBuffer.segmentation;
}
