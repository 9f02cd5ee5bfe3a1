//! Frames from a V4L2 capture device (a USB camera, or a Raspberry Pi camera behind its
//! V4L2 driver), by the `v4l` crate, as grey pictures at the calibrated size.

use std::path::Path;

use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture as _;
use v4l::{Device, FourCC};

use crate::body::Camera;
use crate::camera::GrayImage;
use crate::config::CameraConfig;

/// Buffers the driver fills in turn; each frame taken drops as many first, so that it is
/// one captured after the call rather than one queued while the robot was still turning.
const BUFFERS: u32 = 2;

/// A V4L2 device streaming grey (or YUYV, whose luma is taken) frames.
pub struct Capture {
    stream: Stream<'static>,
    fourcc: FourCC,
    width: u32,
    height: u32,
    stride: usize,
    _device: Device,
}

impl Capture {
    /// The device at `path`, set to the camera's calibrated width and height.
    pub fn open(path: &Path, camera: &CameraConfig) -> Result<Capture, String> {
        let name = path.display();
        let device = Device::with_path(path).map_err(|e| format!("camera {name}: {e}"))?;
        let mut format = device.format().map_err(|e| format!("camera {name}: reading its format: {e}"))?;
        (format.width, format.height, format.fourcc) = (camera.lens.width, camera.lens.height, FourCC::new(b"GREY"));
        let mut set = device.set_format(&format).map_err(|e| format!("camera {name}: setting its format: {e}"))?;
        if set.fourcc != FourCC::new(b"GREY") {
            format.fourcc = FourCC::new(b"YUYV");
            set = device.set_format(&format).map_err(|e| format!("camera {name}: setting its format: {e}"))?;
        }
        if (set.width, set.height) != (camera.lens.width, camera.lens.height) {
            return Err(format!(
                "camera {name}: gives {}x{} pictures, not the calibrated {}x{} (camera.width, camera.height)",
                set.width, set.height, camera.lens.width, camera.lens.height
            ));
        }
        if set.fourcc != FourCC::new(b"GREY") && set.fourcc != FourCC::new(b"YUYV") {
            return Err(format!("camera {name}: gives {} pictures; GREY or YUYV is needed", set.fourcc));
        }
        let stream =
            Stream::with_buffers(&device, Type::VideoCapture, BUFFERS).map_err(|e| format!("camera {name}: streaming: {e}"))?;
        Ok(Capture { stream, fourcc: set.fourcc, width: set.width, height: set.height, stride: set.stride as usize, _device: device })
    }
}

impl Camera for Capture {
    fn frame(&mut self) -> Result<GrayImage, String> {
        for _ in 0..BUFFERS {
            self.stream.next().map_err(|e| format!("capture: {e}"))?;
        }
        let (bytes, _) = self.stream.next().map_err(|e| format!("capture: {e}"))?;
        let (width, height) = (self.width as usize, self.height as usize);
        let step = if self.fourcc == FourCC::new(b"YUYV") { 2 } else { 1 };
        let stride = self.stride.max(width * step);
        if bytes.len() < stride * (height - 1) + width * step {
            return Err(format!("capture: a frame of {} bytes, short of {width}x{height}", bytes.len()));
        }
        let pixels = (0..height).flat_map(|row| (0..width).map(move |x| bytes[row * stride + x * step])).collect();
        Ok(GrayImage { width: self.width, height: self.height, pixels })
    }
}
