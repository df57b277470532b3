//! Device creation, the pipeline and bind-group caches, the parameter ring, and the open
//! command encoder into which ops are recorded until something must be read back.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::error::GpuError;

/// The parameter block every kernel reads at binding 0 (see kernels/common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Params {
    pub u0: [u32; 4],
    pub u1: [u32; 4],
    pub f0: [f32; 4],
}

/// Slot size of the parameter ring (the largest `min_uniform_buffer_offset_alignment`).
const SLOT: u64 = 256;
/// Slots per submission; an op that would overflow submits what is recorded first.
const SLOTS: usize = 4096;
/// Bound on every wait for the device.
pub const WAIT: Duration = Duration::from_secs(120);

/// A kernel: its module source, entry point, and how many read-only and read-write storage
/// buffers it binds after the parameter block.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Kernel {
    pub source: &'static str,
    pub entry: &'static str,
    pub reads: u32,
    pub writes: u32,
}

/// What the op being recorded is, for error messages (no formatting unless an error happens).
#[derive(Clone, Copy, Debug, Default)]
pub struct OpTag {
    pub name: &'static str,
    pub sizes: [usize; 4],
}

pub struct Context {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter_name: String,
    /// The adapter runs on the CPU (lavapipe, llvmpipe, WARP).
    pub software: bool,
    layouts: HashMap<(u32, u32), (wgpu::BindGroupLayout, wgpu::PipelineLayout)>,
    pipelines: HashMap<Kernel, wgpu::ComputePipeline>,
    bind_groups: HashMap<[u64; 6], wgpu::BindGroup>,
    ring: wgpu::Buffer,
    staged: Vec<u8>,
    used: usize,
    encoder: Option<wgpu::CommandEncoder>,
    errors: Arc<Mutex<Option<String>>>,
    lost: Arc<Mutex<Option<String>>>,
    pub last_op: OpTag,
    sticky: Option<GpuError>,
}

impl Context {
    /// Opens the first adapter wgpu finds (a real GPU first, then software Vulkan or GL).
    pub fn new() -> Result<Self, GpuError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| GpuError::NoAdapter {
            detail: e.to_string(),
        })?;
        let info = adapter.get_info();
        let adapter_name = format!("{} ({:?})", info.name, info.backend);
        let software = info.device_type == wgpu::DeviceType::Cpu;
        let mut limits = wgpu::Limits::downlevel_defaults();
        let have = adapter.limits();
        limits.max_storage_buffer_binding_size = have.max_storage_buffer_binding_size;
        limits.max_buffer_size = have.max_buffer_size;
        limits.max_storage_buffers_per_shader_stage =
            have.max_storage_buffers_per_shader_stage.min(8);
        limits.max_compute_workgroups_per_dimension = have.max_compute_workgroups_per_dimension;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("visor"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device {
            adapter: adapter_name.clone(),
            detail: e.to_string(),
        })?;
        let errors = Arc::new(Mutex::new(None));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut g = sink.lock().unwrap_or_else(|p| p.into_inner());
            if g.is_none() {
                *g = Some(e.to_string());
            }
        }));
        let lost = Arc::new(Mutex::new(None));
        let lsink = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            *lsink.lock().unwrap_or_else(|p| p.into_inner()) = Some(format!("{reason:?}: {msg}"));
        });
        let ring = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: SLOT * SLOTS as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Context {
            device,
            queue,
            adapter_name,
            software,
            layouts: HashMap::new(),
            pipelines: HashMap::new(),
            bind_groups: HashMap::new(),
            ring,
            staged: vec![0; SLOT as usize * SLOTS],
            used: 0,
            encoder: None,
            errors,
            lost,
            last_op: OpTag::default(),
            sticky: None,
        })
    }

    fn layout(
        &mut self,
        reads: u32,
        writes: u32,
    ) -> &(wgpu::BindGroupLayout, wgpu::PipelineLayout) {
        let device = &self.device;
        self.layouts.entry((reads, writes)).or_insert_with(|| {
            let mut entries = vec![wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64),
                },
                count: None,
            }];
            for b in 0..reads + writes {
                entries.push(wgpu::BindGroupLayoutEntry {
                    binding: 1 + b,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: b < reads,
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                });
            }
            let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: None,
                entries: &entries,
            });
            let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: None,
                bind_group_layouts: &[Some(&bgl)],
                immediate_size: 0,
            });
            (bgl, pl)
        })
    }

    /// Compiles (once) the pipeline of a kernel; shader errors become [`GpuError::Op`].
    fn pipeline(&mut self, k: Kernel) -> Result<(), GpuError> {
        if self.pipelines.contains_key(&k) {
            return Ok(());
        }
        let src = format!("{}\n{}", include_str!("kernels/common.wgsl"), k.source);
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(k.entry),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            });
        let (_, pl) = self.layout(k.reads, k.writes);
        let pl = pl.clone();
        let p = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(k.entry),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(k.entry),
                compilation_options: Default::default(),
                cache: None,
            });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Op {
                op: k.entry,
                sizes: "pipeline creation".into(),
                detail: e.to_string(),
            });
        }
        self.pipelines.insert(k, p);
        Ok(())
    }

    /// Records one dispatch of `k` over `groups` workgroups with `params`, binding `bufs` (read-only
    /// first). Nothing is submitted until [`flush`](Self::flush).
    pub fn dispatch(
        &mut self,
        tag: OpTag,
        k: Kernel,
        params: Params,
        bufs: &[(&wgpu::Buffer, u64)],
        groups: [u32; 3],
    ) {
        if self.sticky.is_some() || groups.contains(&0) {
            return;
        }
        self.last_op = tag;
        if let Err(e) = self.pipeline(k) {
            self.sticky = Some(e);
            return;
        }
        if self.used == SLOTS {
            self.flush();
        }
        let slot = self.used;
        self.used += 1;
        let off = slot * SLOT as usize;
        self.staged[off..off + std::mem::size_of::<Params>()]
            .copy_from_slice(bytemuck::bytes_of(&params));
        let mut key = [0u64; 6];
        key[0] = ((k.reads as u64) << 32) | k.writes as u64;
        for (i, (_, id)) in bufs.iter().enumerate() {
            key[1 + i] = *id;
        }
        if !self.bind_groups.contains_key(&key) {
            let (bgl, _) = self.layout(k.reads, k.writes);
            let bgl = bgl.clone();
            let mut entries = vec![wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &self.ring,
                    offset: 0,
                    size: wgpu::BufferSize::new(std::mem::size_of::<Params>() as u64),
                }),
            }];
            for (i, (b, _)) in bufs.iter().enumerate() {
                entries.push(wgpu::BindGroupEntry {
                    binding: 1 + i as u32,
                    resource: b.as_entire_binding(),
                });
            }
            let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &bgl,
                entries: &entries,
            });
            self.bind_groups.insert(key, bg);
        }
        let pipeline = &self.pipelines[&k];
        let bg = &self.bind_groups[&key];
        let enc = self.encoder.get_or_insert_with(|| {
            self.device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("visor step"),
                })
        });
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: None,
            timestamp_writes: None,
        });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, bg, &[off as u32]);
        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
    }

    /// Submits everything recorded (one submission per training step in normal use).
    pub fn flush(&mut self) {
        if let Some(enc) = self.encoder.take() {
            if self.used > 0 {
                self.queue
                    .write_buffer(&self.ring, 0, &self.staged[..self.used * SLOT as usize]);
            }
            self.queue.submit([enc.finish()]);
        }
        self.used = 0;
    }

    /// Waits (bounded) for submitted work.
    pub fn wait(&mut self) {
        if self.sticky.is_some() {
            return;
        }
        match self.device.poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(WAIT),
        }) {
            Ok(_) => {}
            Err(wgpu::PollError::Timeout) => {
                self.sticky = Some(GpuError::Timeout {
                    op: self.last_op.name,
                    seconds: WAIT.as_secs(),
                })
            }
            Err(e) => {
                self.sticky = Some(GpuError::Lost {
                    op: self.last_op.name,
                    detail: e.to_string(),
                })
            }
        }
        self.check_async();
    }

    fn check_async(&mut self) {
        if self.sticky.is_some() {
            return;
        }
        if let Some(d) = self.lost.lock().unwrap_or_else(|p| p.into_inner()).take() {
            self.sticky = Some(GpuError::Lost {
                op: self.last_op.name,
                detail: d,
            });
        } else if let Some(d) = self.errors.lock().unwrap_or_else(|p| p.into_inner()).take() {
            let t = self.last_op;
            self.sticky = Some(GpuError::Op {
                op: t.name,
                sizes: format!("{:?}", t.sizes),
                detail: d,
            });
        }
    }

    /// The first error since creation, if any: once set, ops are skipped and reads return zeros.
    pub fn error(&mut self) -> Option<&GpuError> {
        self.check_async();
        self.sticky.as_ref()
    }

    /// Copies `size` bytes of `src` back to the host (flushes and waits, bounded).
    pub fn read_bytes(&mut self, src: &wgpu::Buffer, size: u64) -> Vec<u8> {
        self.flush();
        if size == 0 || self.sticky.is_some() {
            return vec![0; size as usize];
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        enc.copy_buffer_to_buffer(src, 0, &staging, 0, size);
        self.queue.submit([enc.finish()]);
        let slice = staging.slice(..);
        let ok = Arc::new(Mutex::new(None));
        let ok2 = ok.clone();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            *ok2.lock().unwrap_or_else(|p| p.into_inner()) = Some(r.is_ok())
        });
        self.wait();
        let mapped = *ok.lock().unwrap_or_else(|p| p.into_inner());
        if mapped != Some(true) {
            if self.sticky.is_none() {
                self.sticky = Some(GpuError::Lost {
                    op: self.last_op.name,
                    detail: "readback buffer could not be mapped".into(),
                });
            }
            return vec![0; size as usize];
        }
        let out = match slice.get_mapped_range() {
            Ok(view) => view.to_vec(),
            Err(e) => {
                self.sticky = Some(GpuError::Lost {
                    op: self.last_op.name,
                    detail: format!("readback: {e}"),
                });
                vec![0; size as usize]
            }
        };
        staging.unmap();
        out
    }
}
