// Key + fill directional lights, hemispheric ambient, Lambert diffuse and a little Blinn-Phong
// specular, in linear space; written out as sRGB.
uniform vec4 u_base_color;      // linear RGBA (glTF baseColorFactor)
uniform sampler2D u_base_texture;
uniform bool u_has_texture;
uniform vec3 u_eye;
uniform vec3 u_key_direction;   // towards the light, unit
uniform vec3 u_fill_direction;
uniform vec3 u_tint;            // multiplies the result (1 normally)

in vec3 v_position;
in vec3 v_normal;
in vec2 v_uv;
in vec4 v_color;                // linear RGBA vertex colour, multiplies the base colour
out vec4 f_color;

// Gamma 2 instead of the exact sRGB curve: pow() is costly per pixel on llvmpipe and the
// difference is not visible in shading.
vec3 srgb_to_linear(vec3 c) { return c * c; }
vec3 linear_to_srgb(vec3 c) { return sqrt(clamp(c, 0.0, 1.0)); }

void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    vec4 base = u_base_color * v_color;
    if (u_has_texture) {
        vec4 texel = texture(u_base_texture, v_uv);
        base *= vec4(srgb_to_linear(texel.rgb), texel.a);
    }
    vec3 view = normalize(u_eye - v_position);
    float key = max(dot(n, u_key_direction), 0.0);
    float fill = max(dot(n, u_fill_direction), 0.0);
    vec3 ambient = mix(vec3(0.10, 0.09, 0.08), vec3(0.22, 0.25, 0.30), 0.5 + 0.5 * n.y);
    vec3 diffuse = ambient + key * vec3(1.00, 0.96, 0.90) + fill * vec3(0.30, 0.35, 0.45);
    float h = max(dot(n, normalize(u_key_direction + view)), 0.0);
    float h4 = (h * h) * (h * h);
    float h16 = (h4 * h4) * (h4 * h4);
    float specular = key > 0.0 ? h16 * h16 * h16 * 0.25 : 0.0;  // h^48
    vec3 color = (base.rgb * diffuse + specular) * u_tint;
    f_color = vec4(linear_to_srgb(color), 1.0);
}
