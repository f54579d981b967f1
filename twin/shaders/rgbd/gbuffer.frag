#version 450
// hrcell's RGB-D camera, its one fragment pass: the colour lit by the ambient, directional and point
// lights (no shadows, no environment map, no normal maps: the cell has none), and each pixel's
// position in mm in the camera's (OpenGL) frame with the object's per-scene id. The shading model is
// that of SAPIEN's rasterising shaders (Lambert diffuse; Cook-Torrance specular with the GGX
// distribution, Smith-Schlick visibility with k = (r + 1)^2 / 8 and Schlick's Fresnel in its
// spherical-Gaussian form, Karis 2013, "Real Shading in Unreal Engine 4"; gamma 2.2), so the pictures
// are those of SAPIEN's "minimal" shader at less cost (tests/unit/twin/test_camera.py).

layout(constant_id = 0) const int NUM_DIRECTIONAL_LIGHTS = 0;
layout(constant_id = 1) const int NUM_POINT_LIGHTS = 0;

layout(set = 0, binding = 0) uniform CameraBuffer {
  mat4 viewMatrix;
  mat4 projectionMatrix;
  mat4 viewMatrixInverse;
  mat4 projectionMatrixInverse;
  float width;
  float height;
} cameraBuffer;

// SAPIEN tells a descriptor set's kind by its binding 0, so the fragment stage declares it too.
layout(set = 1, binding = 0) uniform ObjectTransformBuffer {
  mat4 modelMatrix;
} objectTransformBuffer;

layout(set = 1, binding = 1) uniform ObjectDataBuffer {
  uvec4 segmentation;
  float transparency;
  int shadeFlat;
} objectDataBuffer;

layout(set = 2, binding = 0) uniform MaterialBuffer {
  vec4 emission;
  vec4 baseColor;
  float fresnel;
  float roughness;
  float metallic;
  float transmission;
  float ior;
  float transmissionRoughness;
  int textureMask;
  int padding1;
  vec4 textureTransforms[6];
} materialBuffer;

layout(set = 2, binding = 1) uniform sampler2D colorTexture;
layout(set = 2, binding = 2) uniform sampler2D roughnessTexture;
layout(set = 2, binding = 4) uniform sampler2D metallicTexture;
layout(set = 2, binding = 5) uniform sampler2D emissionTexture;

struct PointLight {
  vec4 position;
  vec4 emission;
};

struct DirectionalLight {
  vec4 direction;
  vec4 emission;
};

struct SpotLight {
  vec4 position;
  vec4 direction;
  vec4 emission;
};

layout(set = 3, binding = 0) uniform SceneBuffer {
  vec4 ambientLight;
  PointLight pointLights[10];
  DirectionalLight directionalLights[3];
  SpotLight spotLights[10];
  SpotLight texturedLights[1];
} sceneBuffer;

layout(location = 0) in vec4 inPosition;
layout(location = 1) in vec2 inUV;
layout(location = 2) in flat uvec4 inSegmentation;
layout(location = 3) in vec3 inNormal;

layout(location = 0) out vec4 outColor;
layout(location = 1) out ivec4 outPositionSegmentation;

const float PI = 3.141592653589793;

// The material's texture `slot` (bit `slot` of textureMask) at this fragment, else its constant.
vec4 sampled(int slot, sampler2D tex, vec4 constant) {
  if ((materialBuffer.textureMask & (1 << slot)) == 0) {
    return constant;
  }
  vec4 t = materialBuffer.textureTransforms[slot];
  return texture(tex, inUV * t.zw + t.xy);
}

// Light of `radiance` arriving along the unit vector `toLight`, reflected toward the unit `toEye`.
vec3 reflected(vec3 toLight, vec3 radiance, vec3 n, vec3 toEye, vec3 diffuseAlbedo, vec3 f0, float roughness) {
  float nl = clamp(dot(n, toLight), 0.0, 1.0);
  vec3 h = toLight + toEye;
  h = dot(h, h) < 1e-6 ? vec3(0.0) : normalize(h);
  float nh = clamp(dot(n, h), 1e-6, 1.0);
  float vh = clamp(dot(toEye, h), 1e-6, 1.0);
  float nv = clamp(dot(n, toEye), 1e-6, 1.0);
  float a2 = roughness * roughness * roughness * roughness;
  float k = (roughness + 1.0) * (roughness + 1.0) / 8.0;
  vec3 fresnel = f0 + (1.0 - f0) * pow(2.0, (-5.55473 * vh - 6.98316) * vh);
  float lobe = nh * nh * (a2 - 1.0) + 1.0;
  float denominator = max(4.0 * PI * lobe * lobe * (nv * (1.0 - k) + k) * (nl * (1.0 - k) + k), 1e-6);
  return radiance * nl * (diffuseAlbedo / PI + fresnel * a2 / denominator);
}

void main() {
  vec4 albedo = sampled(0, colorTexture, materialBuffer.baseColor);
  albedo.a *= 1.0 - objectDataBuffer.transparency;
  if (albedo.a == 0.0) {
    discard;
  }
  vec3 emission = sampled(4, emissionTexture, materialBuffer.emission).rgb;
  float roughness = sampled(1, roughnessTexture, vec4(materialBuffer.roughness)).r;
  float metallic = sampled(3, metallicTexture, vec4(materialBuffer.metallic)).r;

  vec3 p = inPosition.xyz / inPosition.w;
  vec3 n = objectDataBuffer.shadeFlat == 0 ? normalize(inNormal)
                                           : -normalize(cross(dFdx(inPosition).xyz, dFdy(inPosition).xyz));
  vec3 toEye = -normalize(p);
  vec3 diffuseAlbedo = albedo.rgb * (1.0 - metallic);
  vec3 f0 = materialBuffer.fresnel * 0.08 * (1.0 - metallic) + albedo.rgb * metallic;

  vec3 color = emission + sceneBuffer.ambientLight.rgb * albedo.rgb;
  for (int i = 0; i < NUM_DIRECTIONAL_LIGHTS; ++i) {
    vec3 toLight = -(mat3(cameraBuffer.viewMatrix) * sceneBuffer.directionalLights[i].direction.xyz);
    color += reflected(toLight, sceneBuffer.directionalLights[i].emission.rgb, n, toEye, diffuseAlbedo, f0, roughness);
  }
  for (int i = 0; i < NUM_POINT_LIGHTS; ++i) {
    vec3 l = (cameraBuffer.viewMatrix * vec4(sceneBuffer.pointLights[i].position.xyz, 1.0)).xyz - p;
    float d2 = dot(l, l);
    if (d2 > 0.0) {
      color += reflected(normalize(l), sceneBuffer.pointLights[i].emission.rgb / max(d2, 1e-8), n, toEye,
                         diffuseAlbedo, f0, roughness);
    }
  }
  outColor = vec4(clamp(pow(color, vec3(1.0 / 2.2)), vec3(0.0), vec3(1.0)), albedo.a);
  outPositionSegmentation = ivec4(ivec3(inPosition.xyz * 1000.0), int(inSegmentation[1]));
}
