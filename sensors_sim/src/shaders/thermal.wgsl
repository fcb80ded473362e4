// Thermal (LWIR) and RGB rendering of the sartwin world. World coordinates are NED metres
// relative to `frame.origin` (the camera's position, so that f32 keeps centimetres far from
// the scenario origin).
//
// Thermal: per pixel the at-sensor radiance
//   L = tau * eps * W(T_obj) + tau * (1 - eps) * W(T_refl) + (1 - tau) * W(T_atm),
// tau = exp(-k d); water's emissivity follows Schlick's Fresnel approximation on a wave-
// perturbed normal and reflects the sky radiance at the mirrored ray's elevation. Counts:
// offset + gain * L * vignetting + column/row fixed-pattern offsets + temporal noise
// (hash-based Gaussian, deterministic per frame seed and pixel), rounded to 14 bits.
// A second target carries the instance id of what each pixel sees (0 = no instance).

struct Frame {
    clip_from_world: mat4x4<f32>,
    // xyz: camera position relative to the render origin (always 0 here), w: time, s.
    camera: vec4<f32>,
    // x: extinction 1/m, y: W(T_atm), z: W(sky zenith), w: W(sky at the horizon).
    atmosphere: vec4<f32>,
    // x: offset counts, y: gain counts per radiance, z: temporal noise sigma, counts,
    // w: vignetting (fractional signal loss at the image corner).
    response: vec4<f32>,
    // x: fx, y: fy, z: cx, w: cy (pixels).
    intrinsics: vec4<f32>,
    // x: wave slope sigma (sea state), y: sun elevation sin, z: water origin north, w: east.
    sea: vec4<f32>,
    // x: frame seed, y: width, z: height, w: unused.
    ids: vec4<u32>,
};

struct Surface {
    // x: W(T_obj), y: normal emissivity, z: kind (0 solid, 1 water, 2 sky), w: instance id.
    thermal: vec4<f32>,
    // rgb albedo for the mapping camera, a: texture contrast.
    albedo: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<uniform> surfaces: array<Surface, 256>;
@group(0) @binding(2) var<uniform> actors: array<mat4x4<f32>, 64>;
// Column offsets in 0..640 then row offsets from 640, counts (packed in vec4s).
@group(0) @binding(3) var<uniform> fpn: array<vec4<f32>, 320>;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) surface: u32,
    @location(3) actor: u32,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) @interpolate(flat) surface: u32,
};

const SKY_ACTOR: u32 = 65535u;
const SKY_RADIUS_M: f32 = 2500.0;

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var out: VertexOut;
    var p = vec4<f32>(v.position, 1.0);
    var n = vec4<f32>(v.normal, 0.0);
    if (v.actor == SKY_ACTOR) {
        p = vec4<f32>(frame.camera.xyz + v.position * SKY_RADIUS_M, 1.0);
    } else if (v.actor > 0u) {
        let m = actors[min(v.actor, 63u)];
        p = m * p;
        n = m * n;
    }
    out.clip = frame.clip_from_world * p;
    out.world = p.xyz;
    out.normal = n.xyz;
    out.surface = v.surface;
    return out;
}

fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn unit(h: u32) -> f32 {
    return (f32(h >> 8u) + 0.5) / 16777216.0;
}

// Sky radiance seen along a direction (NED, unit): colder at the zenith, close to the air's
// at the horizon (the path through the air grows as 1 / sin(elevation)).
fn sky_radiance(dir: vec3<f32>) -> f32 {
    let elevation_sin = clamp(-dir.z, 0.0, 1.0);
    let f = pow(elevation_sin, 0.35);
    return mix(frame.atmosphere.w, frame.atmosphere.z, f);
}

fn wave_normal(world: vec3<f32>) -> vec3<f32> {
    let a = frame.sea.x;
    let t = frame.camera.w;
    let p = world.xy + frame.sea.zw;
    let sx = a * (sin(0.31 * p.x + 0.17 * p.y + 1.3 * t) + 0.6 * sin(1.13 * p.x - 0.71 * p.y + 2.1 * t)
        + 0.35 * sin(2.9 * p.x + 2.3 * p.y + 3.7 * t));
    let sy = a * (sin(0.23 * p.y - 0.29 * p.x + 1.1 * t) + 0.6 * sin(0.97 * p.y + 0.83 * p.x + 1.7 * t)
        + 0.35 * sin(3.1 * p.y - 2.7 * p.x + 4.1 * t));
    return normalize(vec3<f32>(sx, sy, -1.0));
}

struct ThermalOut {
    @location(0) counts: u32,
    @location(1) instance: u32,
};

@fragment
fn fs_thermal(in: VertexOut) -> ThermalOut {
    let s = surfaces[min(in.surface, 255u)];
    let to_camera = frame.camera.xyz - in.world;
    let d = length(to_camera);
    let view = to_camera / max(d, 1e-3);
    var radiance: f32;
    if (s.thermal.z > 1.5) {
        radiance = sky_radiance(-view);
    } else {
        var eps = s.thermal.y;
        var reflected = frame.atmosphere.y;
        if (s.thermal.z > 0.5) {
            let n = wave_normal(in.world);
            let c = clamp(abs(dot(n, view)), 0.0, 1.0);
            let r0 = 1.0 - eps;
            eps = 1.0 - (r0 + (1.0 - r0) * pow(1.0 - c, 5.0));
            var mirrored = reflect(-view, n);
            mirrored.z = -abs(mirrored.z);
            reflected = sky_radiance(mirrored);
        }
        let tau = exp(-frame.atmosphere.x * d);
        radiance = tau * eps * s.thermal.x + tau * (1.0 - eps) * reflected + (1.0 - tau) * frame.atmosphere.y;
    }
    let px = in.clip.xy - vec2<f32>(0.5, 0.5);
    let r = (px - frame.intrinsics.zw) / frame.intrinsics.xy;
    // Normalised so that the image corner has r2 ~ 1.
    let r2 = dot(r, r) / 0.79;
    let vignetting = 1.0 - frame.response.w * r2;
    let x = u32(px.x);
    let y = u32(px.y);
    let column = fpn[x / 4u][x % 4u];
    let row_index = 640u + y;
    let row = fpn[row_index / 4u][row_index % 4u];
    let h = pcg(x + pcg(y + pcg(frame.ids.x)));
    let u1 = unit(h);
    let u2 = unit(pcg(h));
    let gauss = sqrt(-2.0 * log(u1)) * cos(6.2831853 * u2);
    let counts = frame.response.x + frame.response.y * radiance * vignetting + column + row
        + frame.response.z * gauss;
    var out: ThermalOut;
    out.counts = u32(clamp(round(counts), 0.0, 16383.0));
    out.instance = u32(s.thermal.w);
    return out;
}

// Nadir RGB mapping camera: per-material albedo with a procedural texture (value noise on
// the world position, so features stay put as the camera moves) under a sun term.
fn value_noise(p: vec2<f32>) -> f32 {
    let i = vec2<i32>(floor(p));
    let f = fract(p);
    let w = f * f * (3.0 - 2.0 * f);
    let h00 = unit(pcg(u32(i.x) + pcg(u32(i.y))));
    let h10 = unit(pcg(u32(i.x + 1) + pcg(u32(i.y))));
    let h01 = unit(pcg(u32(i.x) + pcg(u32(i.y + 1))));
    let h11 = unit(pcg(u32(i.x + 1) + pcg(u32(i.y + 1))));
    return mix(mix(h00, h10, w.x), mix(h01, h11, w.x), w.y);
}

@fragment
fn fs_rgb(in: VertexOut) -> @location(0) vec4<f32> {
    let s = surfaces[min(in.surface, 255u)];
    if (s.thermal.z > 1.5) {
        return vec4<f32>(0.55, 0.7, 0.9, 1.0);
    }
    let p = in.world.xy + frame.sea.zw;
    let texture = 0.5 * value_noise(p * 1.7) + 0.3 * value_noise(p * 6.1) + 0.2 * value_noise(p * 23.0);
    let shade = 0.55 + 0.45 * clamp(-normalize(in.normal).z, 0.0, 1.0) * (0.4 + 0.6 * frame.sea.y);
    let c = s.albedo.rgb * (1.0 + s.albedo.a * (texture - 0.5) * 2.0) * shade;
    return vec4<f32>(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
}
