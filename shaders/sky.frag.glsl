#version 330 core
// Backdrop: a gradient from the horizon haze up to a near-black top, lifted by the beat pulse.
// The camera never rolls, so the gradient depends on screen height only (cheap per pixel).
noperspective in float v_ndc_y;

uniform float u_horizon_y;     // screen height (NDC) of the horizon
uniform vec3 u_sky_top;
uniform vec3 u_horizon;        // haze colour, shared with the floor fog

out vec4 frag_color;

void main() {
    float up = clamp((v_ndc_y - u_horizon_y) / max(1.0 - u_horizon_y, 1e-3), 0.0, 1.0);
    frag_color = vec4(mix(u_horizon, u_sky_top, up * (2.0 - up)), 1.0);
}
