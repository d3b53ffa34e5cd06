#version 330 core
// A single triangle covering the screen; the sky only needs the pixel's height on screen.
const vec2 corners[3] = vec2[3](vec2(-1.0, -1.0), vec2(3.0, -1.0), vec2(-1.0, 3.0));

noperspective out float v_ndc_y;

void main() {
    v_ndc_y = corners[gl_VertexID].y;
    gl_Position = vec4(corners[gl_VertexID], 0.0, 1.0);
}
