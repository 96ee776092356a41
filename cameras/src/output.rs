//! Frames into a V4L2 output node: in the HIL guest, vivid loops its output
//! node into the capture node of the same instance (`loop_video`), so what
//! is written here is what the runtime's cameras see.

use crate::config::PixelFormat;
use crate::error::CameraError;
use image::RgbImage;
use std::sync::Arc;
use v4l::device::Handle;
use v4l::v4l2::{self, vidioc};
use v4l::v4l_sys::{v4l2_buffer, v4l2_requestbuffers};
use v4l::video::Output as _;
use v4l::{Device, Format, FourCC};

/// Buffers requested for an output node.
const OUTPUT_BUFFERS: u32 = 4;
/// Buffers queued before the stream is started (vivid's output queue, like
/// many, starts only with two queued).
const QUEUED_BEFORE_START: usize = 2;
/// `V4L2_BUF_TYPE_VIDEO_OUTPUT`.
const BUF_TYPE_OUTPUT: u32 = 2;
/// `V4L2_MEMORY_MMAP`.
const MEMORY_MMAP: u32 = 1;
/// `V4L2_FIELD_NONE`.
const FIELD_NONE: u32 = 1;

struct Mapped {
    ptr: *mut u8,
    len: usize,
}

/// An open output node streaming packed RGB24 frames of one size.
///
/// The buffer queue is driven here with the raw ioctls rather than with the
/// `v4l` crate's output stream: that stream queues one buffer at a time and
/// waits for it, which never starts a driver that needs several queued.
pub struct OutputNode {
    device: String,
    handle: Arc<Handle>,
    bufs: Vec<Mapped>,
    fresh: usize,
    streaming: bool,
    width_px: u32,
    height_px: u32,
    stride: u32,
}

// SAFETY: the mappings belong to this node alone and live until its drop.
unsafe impl Send for OutputNode {}

fn io_err<'a>(
    device: &'a str,
    what: &'static str,
) -> impl FnOnce(std::io::Error) -> CameraError + 'a {
    move |source| CameraError::Io {
        camera: "output",
        device: device.to_string(),
        what,
        source,
    }
}

/// Runs the V4L2 ioctl `request` (named `what` in an error) with `arg` on
/// `fd` of `device`.
///
/// # Safety
///
/// `request` must take a `T`: `VIDIOC_REQBUFS` a `v4l2_requestbuffers`, the
/// buffer ioctls a `v4l2_buffer`, stream on and off the buffer type (`u32`).
unsafe fn ioctl_with<T>(
    fd: std::os::raw::c_int,
    request: vidioc::_IOC_TYPE,
    arg: &mut T,
    device: &str,
    what: &'static str,
) -> Result<(), CameraError> {
    // SAFETY: the caller pairs `request` with its argument type; `arg` is a
    // valid, exclusive `T` for the whole call.
    unsafe { v4l2::ioctl(fd, request, (arg as *mut T).cast()) }.map_err(io_err(device, what))
}

/// [`ioctl_with`] for the request named `$request` in `vidioc`, its name the
/// error's `what`.
macro_rules! vidioc {
    ($fd:expr, $request:ident, $arg:expr, $device:expr) => {
        ioctl_with($fd, vidioc::$request, $arg, $device, stringify!($request))
    };
}

fn buffer(index: u32) -> v4l2_buffer {
    // SAFETY: v4l2_buffer is a plain C struct; all-zero is a valid value.
    let mut b: v4l2_buffer = unsafe { std::mem::zeroed() };
    b.index = index;
    b.type_ = BUF_TYPE_OUTPUT;
    b.memory = MEMORY_MMAP;
    b
}

impl OutputNode {
    /// Opens `device` as an RGB24 output of `width_px` x `height_px` and
    /// maps its buffers.
    pub fn open(device: &str, width_px: u32, height_px: u32) -> Result<Self, CameraError> {
        let camera = "output";
        let dev = Device::with_path(device).map_err(|source| CameraError::Missing {
            camera,
            device: device.to_string(),
            source,
        })?;
        let handle = dev.handle();
        let fd = handle.fd();
        // Blocking dequeues: a frame waits for the driver to free a buffer.
        // SAFETY: fcntl on a descriptor this process owns.
        unsafe {
            let fl = libc::fcntl(fd, libc::F_GETFL);
            libc::fcntl(fd, libc::F_SETFL, fl & !libc::O_NONBLOCK);
        }
        let fourcc = FourCC::new(&PixelFormat::Rgb24.fourcc());
        let got = dev
            .set_format(&Format::new(width_px, height_px, fourcc))
            .map_err(io_err(device, "VIDIOC_S_FMT"))?;
        if got.fourcc != fourcc || (got.width, got.height) != (width_px, height_px) {
            return Err(CameraError::Refused {
                camera,
                device: device.to_string(),
                message: format!(
                    "output {width_px}x{height_px} RGB3 refused; the driver chose {}x{} {}",
                    got.width, got.height, got.fourcc
                ),
            });
        }
        // SAFETY: plain C struct, zero is valid; REQBUFS fills `count`.
        let mut req: v4l2_requestbuffers = unsafe { std::mem::zeroed() };
        req.count = OUTPUT_BUFFERS;
        req.type_ = BUF_TYPE_OUTPUT;
        req.memory = MEMORY_MMAP;
        // SAFETY: VIDIOC_REQBUFS with a v4l2_requestbuffers.
        unsafe { vidioc!(fd, VIDIOC_REQBUFS, &mut req, device)? };
        let mut node = Self {
            device: device.to_string(),
            handle,
            bufs: Vec::new(),
            fresh: 0,
            streaming: false,
            width_px,
            height_px,
            stride: got.stride.max(width_px * 3),
        };
        for index in 0..req.count {
            let mut b = buffer(index);
            // SAFETY: VIDIOC_QUERYBUF with a v4l2_buffer.
            unsafe { vidioc!(fd, VIDIOC_QUERYBUF, &mut b, device)? };
            // SAFETY: maps the driver's buffer `index` at the offset it gave.
            let ptr = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    b.length as usize,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    fd,
                    b.m.offset as libc::off_t,
                )
            };
            if ptr == libc::MAP_FAILED {
                return Err(io_err(device, "mmap")(std::io::Error::last_os_error()));
            }
            node.bufs.push(Mapped {
                ptr: ptr.cast(),
                len: b.length as usize,
            });
        }
        Ok(node)
    }

    /// Queues one frame (it must have the node's size); blocks while every
    /// buffer is queued, until the driver has taken one.
    pub fn write(&mut self, img: &RgbImage) -> Result<(), CameraError> {
        if img.dimensions() != (self.width_px, self.height_px) {
            return Err(CameraError::Refused {
                camera: "output",
                device: self.device.clone(),
                message: format!(
                    "frame of {}x{} px for a {}x{} output",
                    img.width(),
                    img.height(),
                    self.width_px,
                    self.height_px
                ),
            });
        }
        let fd = self.handle.fd();
        let index = if self.fresh < self.bufs.len() {
            self.fresh += 1;
            self.fresh - 1
        } else {
            let mut b = buffer(0);
            // SAFETY: VIDIOC_DQBUF with a v4l2_buffer.
            unsafe { vidioc!(fd, VIDIOC_DQBUF, &mut b, &self.device)? };
            b.index as usize
        };
        let Some(m) = self.bufs.get(index) else {
            return Err(io_err(&self.device, "VIDIOC_DQBUF")(
                std::io::Error::from_raw_os_error(libc::EINVAL),
            ));
        };
        // SAFETY: the mapping is `len` bytes and owned by this node; the
        // driver does not touch a buffer that is not queued.
        let dst = unsafe { std::slice::from_raw_parts_mut(m.ptr, m.len) };
        let row = self.width_px as usize * 3;
        let stride = self.stride as usize;
        let src: &[u8] = img;
        for (y, line) in src.chunks_exact(row).enumerate() {
            if let Some(d) = dst.get_mut(y * stride..y * stride + row) {
                d.copy_from_slice(line);
            }
        }
        let mut b = buffer(index as u32);
        b.bytesused = (stride * self.height_px as usize).min(m.len) as u32;
        b.field = FIELD_NONE;
        // SAFETY: VIDIOC_QBUF with a v4l2_buffer.
        unsafe { vidioc!(fd, VIDIOC_QBUF, &mut b, &self.device)? };
        if !self.streaming && self.fresh >= QUEUED_BEFORE_START.min(self.bufs.len()) {
            let mut t = BUF_TYPE_OUTPUT;
            // SAFETY: VIDIOC_STREAMON with the buffer type.
            unsafe { vidioc!(fd, VIDIOC_STREAMON, &mut t, &self.device)? };
            self.streaming = true;
        }
        Ok(())
    }
}

impl Drop for OutputNode {
    fn drop(&mut self) {
        let fd = self.handle.fd();
        let mut t = BUF_TYPE_OUTPUT;
        // SAFETY: STREAMOFF, then the mappings made in `open` are released
        // once each; errors here leave nothing to undo.
        unsafe {
            let _ = v4l2::ioctl(fd, vidioc::VIDIOC_STREAMOFF, (&mut t as *mut u32).cast());
            for m in &self.bufs {
                libc::munmap(m.ptr.cast(), m.len);
            }
        }
    }
}
