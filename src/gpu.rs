//! Shared wgpu set-up: the one place that creates the instance, picks an
//! adapter without a surface (headless), opens the device and queue, and
//! knows how to read a texture back through a buffer whose rows are padded
//! to wgpu's copy alignment. The hemicube engine uses it now and the
//! renderer will reuse it, so adapter choice, limits and error handling are
//! written once.
//!
//! No adapter is an ordinary error ([`GpuError::NoAdapter`]), never a
//! panic: callers such as `--engine auto` fall back to the CPU engine.

use std::sync::mpsc;

/// The environment variable with which Mesa's software rasterizer
/// (llvmpipe, and lavapipe, its Vulkan driver) reads its number of
/// rasterizer threads when the driver loads.
pub const SOFTWARE_RASTERIZER_THREADS: &str = "LP_NUM_THREADS";

/// Makes Mesa's software rasterizer draw on the thread that submits
/// instead of handing each pass to its rasterizer threads, unless the user
/// chose a thread count in [`SOFTWARE_RASTERIZER_THREADS`]. The hemicube
/// engine renders each hemicube in its own pass of three 64-pixel tiles
/// (see `formfactor::gpu`), too little for rasterizer threads to share:
/// they wait at the end of every pass, and on 2 cores the rows came 25%
/// slower with them than inline, where the other core culls and reduces
/// (room3 at divide 1: 5.9 s with 2 threads, 4.6 s inline;
/// docs/performance.md). Hardware drivers ignore the variable.
///
/// Call it at the start of `main`, before any thread exists and before any
/// [`GpuContext`] is made (the driver reads the variable once).
pub fn rasterize_software_passes_inline() {
    if std::env::var_os(SOFTWARE_RASTERIZER_THREADS).is_none() {
        std::env::set_var(SOFTWARE_RASTERIZER_THREADS, "0");
    }
}

/// The environment variable that turns Mesa's Vulkan device-selection
/// layer off (its manifest's `disable_environment`).
pub const NO_DEVICE_SELECT: &str = "NODEVICE_SELECT";

/// Keeps Mesa's Vulkan device-selection layer from asking a Wayland
/// compositor for the default GPU when there can be none. wgpu enables
/// every surface extension the driver offers, Wayland's among them, and
/// with it the layer calls `wl_display_connect`, which on a machine
/// without a desktop session (no `XDG_RUNTIME_DIR` folder, no
/// `WAYLAND_DISPLAY`) prints "error: XDG_RUNTIME_DIR is invalid or not set
/// in the environment." for every instance: noise a new user reads as a
/// failure. Without a compositor that question has no answer anyway, and
/// wgpu chooses the adapter itself, so the layer is turned off there only;
/// drivers still print their real errors. A user's own
/// [`NO_DEVICE_SELECT`] is kept. Returns whether it turned the layer off.
///
/// Call it at the start of `main`, before any thread exists.
pub fn quiet_headless_device_selection() -> bool {
    let runtime_dir_ok =
        std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|dir| std::path::Path::new(&dir).is_dir());
    let wayland = std::env::var_os("WAYLAND_DISPLAY").is_some()
        || std::env::var_os("WAYLAND_SOCKET").is_some();
    if runtime_dir_ok || wayland || std::env::var_os(NO_DEVICE_SELECT).is_some() {
        return false;
    }
    std::env::set_var(NO_DEVICE_SELECT, "1");
    true
}

/// Everything that can go wrong while setting up or talking to the GPU.
/// Each variant keeps wgpu's own error as its [`source`](std::error::Error::source).
/// All of them are the environment's doing (no adapter, a lost device, out of
/// memory), never the input's: see [`crate::error::Kind`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GpuError {
    /// No adapter (hardware or software) was found.
    #[error("no GPU adapter found")]
    NoAdapter(#[source] wgpu::RequestAdapterError),
    /// The adapter refused to open a device.
    #[error("could not open a device on adapter {adapter}")]
    RequestDevice {
        /// The adapter's name.
        adapter: String,
        /// What wgpu said.
        #[source]
        source: wgpu::RequestDeviceError,
    },
    /// Mapping a read-back buffer failed.
    #[error("could not map a read-back buffer")]
    Map(#[source] wgpu::BufferAsyncError),
    /// A mapped range could not be viewed.
    #[error("could not view a mapped read-back buffer")]
    MapRange(#[source] wgpu::MapRangeError),
    /// A map callback was dropped without running (the device went away).
    #[error("a read-back buffer's map request never completed (the device was lost)")]
    MapNeverCompleted,
    /// Waiting for the device failed (lost device, timeout).
    #[error("waiting for the GPU failed")]
    Poll(#[source] wgpu::PollError),
    /// A window surface could not be created.
    #[error("could not create the window surface")]
    CreateSurface(#[source] wgpu::CreateSurfaceError),
    /// The adapter cannot present to the window.
    #[error("adapter {0} cannot present to this window")]
    CannotPresent(String),
    /// The window surface gave no frame.
    #[error("cannot get a frame from the window surface ({0})")]
    Frame(String),
    /// The device ran out of memory while doing what `doing` says.
    #[error("out of GPU memory {doing}")]
    OutOfMemory {
        /// What was being done ("for a 1536x512 hemicube atlas").
        doing: String,
        /// What wgpu said.
        #[source]
        source: wgpu::Error,
    },
    /// A validation or internal error reported by wgpu while doing `doing`.
    #[error("the GPU reported an error {doing}")]
    Device {
        /// What was being done.
        doing: String,
        /// What wgpu said.
        #[source]
        source: wgpu::Error,
    },
}

impl GpuError {
    /// The error wgpu reported from an error scope: out of memory or
    /// another device error, with what was being done.
    pub fn from_scope(doing: impl Into<String>, source: wgpu::Error) -> GpuError {
        let doing = doing.into();
        match source {
            wgpu::Error::OutOfMemory { .. } => GpuError::OutOfMemory { doing, source },
            source => GpuError::Device { doing, source },
        }
    }
}

/// What the chosen adapter is, in the terms a user wants to read.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    /// The adapter's name as the driver reports it (e.g. "llvmpipe (LLVM 15.0.7, 256 bits)").
    pub name: String,
    /// The graphics API wgpu drives it through ("Vulkan", "Metal", "Dx12", "Gl").
    pub backend: String,
    /// The driver's name and version, when the backend reports them.
    pub driver: String,
    /// True for a software rasterizer (`DeviceType::Cpu`, e.g. Mesa's llvmpipe).
    pub is_software: bool,
}

impl std::fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}{}{})",
            self.name,
            self.backend,
            if self.driver.is_empty() {
                String::new()
            } else {
                format!(", {}", self.driver)
            },
            if self.is_software {
                ", software adapter"
            } else {
                ""
            }
        )
    }
}

/// A headless wgpu device and queue with the adapter they came from.
pub struct GpuContext {
    /// The adapter the device was opened on.
    pub adapter: wgpu::Adapter,
    /// The logical device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.adapter_summary())
            .finish()
    }
}

impl GpuContext {
    /// Opens a device on the best adapter found without a surface
    /// (high-performance preference; a software adapter is accepted when it
    /// is the only one). The environment variables wgpu knows
    /// (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`, ...) are honoured.
    pub fn new() -> Result<GpuContext, GpuError> {
        pollster::block_on(Self::new_async())
    }

    async fn new_async() -> Result<GpuContext, GpuError> {
        // The primary backends (Vulkan, Metal, DX12) only, unless WGPU_BACKEND
        // says otherwise: probing GL through EGL finds nothing Vulkan does
        // not and prints noise on headless machines.
        let mut descriptor = wgpu::InstanceDescriptor::new_without_display_handle();
        descriptor.backends = wgpu::Backends::PRIMARY;
        let instance = wgpu::Instance::new(descriptor.with_env());
        let adapter = match wgpu::util::initialize_adapter_from_env(&instance, None).await {
            Ok(adapter) => adapter,
            Err(_) => instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::HighPerformance,
                    force_fallback_adapter: false,
                    compatible_surface: None,
                    ..Default::default()
                })
                .await
                .map_err(GpuError::NoAdapter)?,
        };
        Self::open(adapter).await
    }

    /// Opens a device on an adapter that can present to a window, and
    /// creates that window's surface from the same instance: the viewer's
    /// way in. `target` is usually an `Arc` of the window, so the surface
    /// may outlive the borrow. The adapter is chosen as by [`GpuContext::new`]
    /// (environment first), with the surface as a constraint.
    pub fn with_surface(
        target: impl Into<wgpu::SurfaceTarget<'static>>,
    ) -> Result<(GpuContext, wgpu::Surface<'static>), GpuError> {
        pollster::block_on(async {
            let mut descriptor = wgpu::InstanceDescriptor::new_without_display_handle();
            descriptor.backends = wgpu::Backends::PRIMARY;
            let instance = wgpu::Instance::new(descriptor.with_env());
            let surface = instance
                .create_surface(target)
                .map_err(GpuError::CreateSurface)?;
            let adapter =
                match wgpu::util::initialize_adapter_from_env(&instance, Some(&surface)).await {
                    Ok(adapter) => adapter,
                    Err(_) => instance
                        .request_adapter(&wgpu::RequestAdapterOptions {
                            power_preference: wgpu::PowerPreference::HighPerformance,
                            force_fallback_adapter: false,
                            compatible_surface: Some(&surface),
                            ..Default::default()
                        })
                        .await
                        .map_err(GpuError::NoAdapter)?,
                };
            let context = Self::open(adapter).await?;
            Ok((context, surface))
        })
    }

    async fn open(adapter: wgpu::Adapter) -> Result<GpuContext, GpuError> {
        let info = adapter.get_info();
        // Take what the adapter offers: large atlas textures and storage
        // buffers make larger batches possible.
        let required_limits = adapter.limits();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("rrv device"),
                required_features: wgpu::Features::empty(),
                required_limits,
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|source| GpuError::RequestDevice {
                adapter: info.name.clone(),
                source,
            })?;
        Ok(GpuContext {
            adapter,
            device,
            queue,
            info,
        })
    }

    /// Name, backend, driver and whether the adapter is a software one.
    pub fn adapter_summary(&self) -> AdapterSummary {
        AdapterSummary {
            name: self.info.name.clone(),
            backend: format!("{:?}", self.info.backend),
            driver: [self.info.driver.as_str(), self.info.driver_info.as_str()]
                .iter()
                .filter(|s| !s.is_empty())
                .cloned()
                .collect::<Vec<_>>()
                .join(" "),
            is_software: self.info.device_type == wgpu::DeviceType::Cpu,
        }
    }

    /// The device's limits.
    pub fn limits(&self) -> wgpu::Limits {
        self.device.limits()
    }

    /// Blocks until submission `index` (or everything submitted, for
    /// `None`) has finished and its map callbacks have run.
    pub fn wait(&self, index: Option<wgpu::SubmissionIndex>) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: index,
                timeout: None,
            })
            .map(|_| ())
            .map_err(GpuError::Poll)
    }

    /// Reads a whole 2D texture back (4-byte texels, e.g. `R32Uint`,
    /// `Rgba8Unorm`) and returns tightly packed rows. A one-shot helper for
    /// tests and the renderer; the hemicube engine overlaps its read-backs
    /// with [`ReadbackBuffer`] instead.
    pub fn read_texture(&self, texture: &wgpu::Texture) -> Result<Vec<u8>, GpuError> {
        let layout = PaddedLayout::new(texture.width(), texture.height(), 4);
        let readback = ReadbackBuffer::new(&self.device, layout, "one-shot read-back");
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        readback.copy_from(&mut encoder, texture);
        let index = self.queue.submit([encoder.finish()]);
        let pending = readback.map();
        self.wait(Some(index))?;
        pending.wait()?;
        let bytes = readback.packed_rows();
        readback.buffer.unmap();
        bytes
    }
}

/// Rows of a `width x height` image whose texel copies must start every row
/// at a multiple of [`wgpu::COPY_BYTES_PER_ROW_ALIGNMENT`] bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PaddedLayout {
    /// Texels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Bytes per texel.
    pub bytes_per_texel: u32,
    /// Bytes per row without padding.
    pub unpadded_bytes_per_row: u32,
    /// Bytes per row in the buffer, a multiple of the copy alignment.
    pub padded_bytes_per_row: u32,
}

impl PaddedLayout {
    /// The layout of a `width x height` image of `bytes_per_texel`-byte texels.
    pub fn new(width: u32, height: u32, bytes_per_texel: u32) -> PaddedLayout {
        let unpadded = width * bytes_per_texel;
        let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        PaddedLayout {
            width,
            height,
            bytes_per_texel,
            unpadded_bytes_per_row: unpadded,
            padded_bytes_per_row: unpadded.div_ceil(align) * align,
        }
    }

    /// Size of the padded buffer in bytes.
    pub fn buffer_size(&self) -> u64 {
        self.padded_bytes_per_row as u64 * self.height as u64
    }
}

/// A `MAP_READ` buffer that receives a texture with padded rows.
pub struct ReadbackBuffer {
    /// The buffer.
    pub buffer: wgpu::Buffer,
    /// How its rows are laid out.
    pub layout: PaddedLayout,
}

/// A map request in flight; [`PendingMap::wait`] returns its outcome once
/// the device has been polled past the submission it depends on.
pub struct PendingMap {
    receiver: mpsc::Receiver<Result<(), wgpu::BufferAsyncError>>,
}

impl PendingMap {
    /// The outcome of the map request. Call after [`GpuContext::wait`] for
    /// the submission that filled the buffer.
    pub fn wait(self) -> Result<(), GpuError> {
        match self.receiver.recv() {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(GpuError::Map(e)),
            Err(_) => Err(GpuError::MapNeverCompleted),
        }
    }
}

impl ReadbackBuffer {
    /// A buffer for images of `layout`.
    pub fn new(device: &wgpu::Device, layout: PaddedLayout, label: &str) -> ReadbackBuffer {
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: layout.buffer_size(),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        ReadbackBuffer { buffer, layout }
    }

    /// Records a copy of mip level 0 of `texture` (which must match the
    /// layout's size) into the buffer.
    pub fn copy_from(&self, encoder: &mut wgpu::CommandEncoder, texture: &wgpu::Texture) {
        self.copy_rows_from(encoder, texture, self.layout.height);
    }

    /// Records a copy of the first `rows` rows of `texture` (as wide as the
    /// layout) into the start of the buffer.
    pub fn copy_rows_from(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        texture: &wgpu::Texture,
        rows: u32,
    ) {
        self.copy_texture(encoder, texture, rows.min(self.layout.height), 1);
    }

    /// Records a copy of the first `layers` layers of the array texture
    /// `texture` (each as wide as the layout and `layout.height / layers`
    /// rows tall, for a layout that stacks every layer of the texture)
    /// into the start of the buffer, layer after layer.
    pub fn copy_layers_from(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        texture: &wgpu::Texture,
        layers: u32,
    ) {
        let total = texture.depth_or_array_layers().max(1);
        self.copy_texture(
            encoder,
            texture,
            self.layout.height / total,
            layers.min(total),
        );
    }

    /// `layers` layers of `rows` rows each, one after the other.
    fn copy_texture(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        texture: &wgpu::Texture,
        rows: u32,
        layers: u32,
    ) {
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &self.buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.layout.padded_bytes_per_row),
                    rows_per_image: Some(rows),
                },
            },
            wgpu::Extent3d {
                width: self.layout.width,
                height: rows,
                depth_or_array_layers: layers,
            },
        );
    }

    /// Asks for the buffer to be mapped for reading; the request completes
    /// when the device is polled after the copy's submission.
    pub fn map(&self) -> PendingMap {
        let (sender, receiver) = mpsc::channel();
        self.buffer
            .slice(..)
            .map_async(wgpu::MapMode::Read, move |result| {
                // The receiver may be gone when the caller gave up; nothing to do then.
                let _ = sender.send(result);
            });
        PendingMap { receiver }
    }

    /// The mapped contents with the row padding removed. The buffer must be
    /// mapped.
    pub fn packed_rows(&self) -> Result<Vec<u8>, GpuError> {
        let view = self.mapped_view()?;
        let l = self.layout;
        let mut out = Vec::with_capacity((l.unpadded_bytes_per_row * l.height) as usize);
        for row in view.chunks(l.padded_bytes_per_row as usize) {
            out.extend_from_slice(&row[..l.unpadded_bytes_per_row as usize]);
        }
        Ok(out)
    }

    /// A view of the mapped bytes, padding included. The buffer must be mapped.
    pub fn mapped_view(&self) -> Result<wgpu::BufferView, GpuError> {
        self.buffer
            .slice(..)
            .get_mapped_range()
            .map_err(GpuError::MapRange)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_rows_are_aligned_and_large_enough() {
        for width in [1, 63, 64, 65, 100, 256, 1000] {
            let l = PaddedLayout::new(width, 3, 4);
            assert_eq!(
                l.padded_bytes_per_row % wgpu::COPY_BYTES_PER_ROW_ALIGNMENT,
                0
            );
            assert!(l.padded_bytes_per_row >= width * 4);
            assert!(l.padded_bytes_per_row < width * 4 + wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
            assert_eq!(l.buffer_size(), l.padded_bytes_per_row as u64 * 3);
        }
    }

    #[test]
    fn summary_names_software_adapters() {
        let s = AdapterSummary {
            name: "llvmpipe".into(),
            backend: "Vulkan".into(),
            driver: String::new(),
            is_software: true,
        };
        assert_eq!(s.to_string(), "llvmpipe (Vulkan, software adapter)");
    }
}
