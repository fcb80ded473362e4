//! Where a thermal frame's time goes (render + readback vs the rest), on a trivial scene.
use msgs::SimTime;
use nalgebra::Vector3;
use sensors_sim::render::Gpu;
use sensors_sim::thermal::{CameraPose, Environment, Materials, Scene, ThermalCamera, ThermalParams};

fn main() {
    let gpu = Gpu::new().expect("gpu");
    println!("{}", gpu.description());
    let spec = sim::WorldSpec { shapes: vec![sim::Shape::Ground { half_size_m: 100.0, material: "grass".into() }] };
    let world = sim::World::build(&spec, 9.8).expect("world");
    let scene = Scene::build(&world, &[], &[], &Materials::shipped()).expect("scene");
    let mut cam = ThermalCamera::new(&gpu, ThermalParams::default(), 1).expect("cam");
    cam.set_scene(&gpu, &scene);
    for (label, pitch) in [("ground fills view", 90.0), ("sky fills view", -60.0)] {
        let pose = CameraPose::looking(Vector3::new(0.0, 0.0, -10.0), 0.0, pitch);
        let n = 200;
        let t0 = std::time::Instant::now();
        for i in 0..n {
            cam.capture(&gpu, &scene, &pose, &Environment::default(), SimTime(i * 33_333_333)).expect("frame");
        }
        println!("{label}: {:.3} ms/frame", t0.elapsed().as_secs_f64() * 1e3 / n as f64);
        let r = sensors_sim::render::Renderer::new(&gpu, 640, 512).expect("renderer");
        let g = r.geometry(&gpu, &scene.vertices, &scene.indices);
        let all = [0..scene.indices.len() as u32];
        let env = Environment::default();
        let fu = cam.frame_uniform(&pose, &env, SimTime::ZERO, 1);
        let su = scene.surface_uniforms(&env);
        let au = scene.actor_transforms();
        let t0 = std::time::Instant::now();
        for _ in 0..n {
            r.render_thermal(&gpu, &g, &all, &fu, &su, &au).expect("render");
        }
        println!("  renderer alone: {:.3} ms/frame", t0.elapsed().as_secs_f64() * 1e3 / n as f64);
        let empty = r.geometry(&gpu, &[], &[]);
        let t0 = std::time::Instant::now();
        for _ in 0..n {
            r.render_thermal(&gpu, &empty, &[], &fu, &su, &au).expect("render");
        }
        println!(
            "  nothing drawn (clear + copy + readback): {:.3} ms/frame",
            t0.elapsed().as_secs_f64() * 1e3 / n as f64
        );
    }
}

#[allow(dead_code)]
fn unused() {}
