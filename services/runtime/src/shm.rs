//! Zero-copy ultrasound frames between processes on the same host (iceoryx2 shared memory), beside
//! `us/frame` on zenoh for everything off-host. The publisher writes the pixels straight into a
//! shared-memory sample; a subscriber reads them in place.
//!
//! The iceoryx2 service name is the zenoh key of `us/frame` (`aorta/<site>/<cell>/us/frame`), so
//! cells never see each other's frames. Ports are not `Send`: create each in the thread that uses it.

use aorta_proto::{KeySpace, Topic};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// Frame metadata in shared memory, before the pixels (the fields of `UltrasoundFrame`).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("aorta.v1.UltrasoundFrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    /// Stamp, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Frame sequence number.
    pub seq: u64,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Isotropic pixel spacing, mm.
    pub mm_per_px: f64,
    /// Imaging depth, mm.
    pub depth_mm: f64,
    /// Centre frequency, MHz.
    pub frequency_mhz: f64,
    /// Gain, dB.
    pub gain_db: f64,
    /// Dynamic range, dB.
    pub dynamic_range_db: f64,
    /// Probe TCP pose in the base frame: x, y, z (m), qw, qx, qy, qz.
    pub probe_pose: [f64; 7],
    /// Transmit focal depth, mm (0: not reported).
    pub focal_depth_mm: f64,
    /// The `us/settings` request the frame was acquired with (0: the configured settings).
    pub settings_seq: u64,
}

impl FrameHeader {
    /// The header of a wire frame (its metadata; the pixels travel beside it).
    pub fn of(m: &aorta_proto::v1::UltrasoundFrame) -> FrameHeader {
        let h = m.header.clone().unwrap_or_default();
        let pose = m.probe_pose.as_ref().map_or([0.0; 7], |p| {
            let (t, q) = (p.position.unwrap_or_default(), p.orientation.unwrap_or_default());
            [t.x, t.y, t.z, q.w, q.x, q.y, q.z]
        });
        FrameHeader {
            stamp_ns: h.stamp_ns,
            seq: h.seq,
            width: m.width,
            height: m.height,
            mm_per_px: m.mm_per_px,
            depth_mm: m.depth_mm,
            frequency_mhz: m.frequency_mhz,
            gain_db: m.gain_db,
            dynamic_range_db: m.dynamic_range_db,
            probe_pose: pose,
            focal_depth_mm: m.focal_depth_mm,
            settings_seq: m.settings_seq,
        }
    }
}

/// Largest frame the service is sized for, bytes (2048 × 2048, the wire limit).
pub const MAX_FRAME_BYTES: usize = 2048 * 2048;

/// Errors of the shared-memory frame path.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// iceoryx2 refused (no /dev/shm, incompatible service, limits).
    #[error("iceoryx2 {what}: {message}")]
    Iceoryx {
        /// What failed.
        what: &'static str,
        /// iceoryx2's message.
        message: String,
    },
    /// Pixel count does not match width × height, or is too large.
    #[error("frame of {len} bytes does not match {width}×{height} (at most {MAX_FRAME_BYTES} bytes)")]
    Size {
        /// Pixels given.
        len: usize,
        /// Width in the header.
        width: u32,
        /// Height in the header.
        height: u32,
    },
}

fn ice(what: &'static str) -> impl FnOnce(&dyn std::fmt::Debug) -> ShmError {
    move |e| ShmError::Iceoryx { what, message: format!("{e:?}") }
}

type FrameService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], FrameHeader>;

fn service(node: &Node<ipc::Service>, keys: &KeySpace) -> Result<FrameService, ShmError> {
    let name: ServiceName =
        keys.topic(Topic::UltrasoundFrame).as_str().try_into().map_err(|e| ice("service name")(&e))?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(1)
        .max_subscribers(8)
        .subscriber_max_buffer_size(2)
        .history_size(0)
        .open_or_create()
        .map_err(|e| ice("open frame service")(&e))
}

fn node() -> Result<Node<ipc::Service>, ShmError> {
    NodeBuilder::new().create::<ipc::Service>().map_err(|e| ice("node")(&e))
}

/// Publishes frames into shared memory.
pub struct FramePublisher {
    publisher: Publisher<ipc::Service, [u8], FrameHeader>,
    _service: FrameService,
    _node: Node<ipc::Service>,
}

impl FramePublisher {
    /// A publisher on the frame service of `keys`' cell.
    pub fn new(keys: &KeySpace) -> Result<FramePublisher, ShmError> {
        let node = node()?;
        let service = service(&node, keys)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(512 * 512)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| ice("publisher")(&e))?;
        Ok(FramePublisher { publisher, _service: service, _node: node })
    }

    /// Sends one frame: the pixels are written once, into the shared sample.
    pub fn send(&self, header: &FrameHeader, pixels: &[u8]) -> Result<(), ShmError> {
        let n = header.width as usize * header.height as usize;
        if pixels.len() != n || n > MAX_FRAME_BYTES {
            return Err(ShmError::Size { len: pixels.len(), width: header.width, height: header.height });
        }
        let mut sample = self.publisher.loan_slice_uninit(n).map_err(|e| ice("loan")(&e))?;
        *sample.user_header_mut() = *header;
        let sample = sample.write_from_slice(pixels);
        sample.send().map_err(|e| ice("send")(&e))?;
        Ok(())
    }
}

/// Receives frames from shared memory.
pub struct FrameSubscriber {
    subscriber: Subscriber<ipc::Service, [u8], FrameHeader>,
    _service: FrameService,
    _node: Node<ipc::Service>,
}

impl FrameSubscriber {
    /// A subscriber on the frame service of `keys`' cell.
    pub fn new(keys: &KeySpace) -> Result<FrameSubscriber, ShmError> {
        let node = node()?;
        let service = service(&node, keys)?;
        let subscriber = service.subscriber_builder().create().map_err(|e| ice("subscriber")(&e))?;
        Ok(FrameSubscriber { subscriber, _service: service, _node: node })
    }

    /// Calls `f(header, pixels)` for each frame waiting (pixels read in place); returns how many.
    /// Frames whose size does not match their header are skipped and counted in the error.
    pub fn drain(&self, mut f: impl FnMut(&FrameHeader, &[u8])) -> Result<usize, ShmError> {
        let mut n = 0;
        while let Some(sample) = self.subscriber.receive().map_err(|e| ice("receive")(&e))? {
            let h = sample.user_header();
            let px = sample.payload();
            if px.len() != h.width as usize * h.height as usize {
                return Err(ShmError::Size { len: px.len(), width: h.width, height: h.height });
            }
            f(h, px);
            n += 1;
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_cross_shared_memory_intact() {
        let keys = KeySpace::new("shmtest", &format!("c{}", std::process::id())).unwrap();
        let publisher = FramePublisher::new(&keys).unwrap();
        let subscriber = FrameSubscriber::new(&keys).unwrap();
        let pixels: Vec<u8> = (0..640 * 480).map(|i| (i % 251) as u8).collect();
        let header = FrameHeader { stamp_ns: 5, seq: 7, width: 640, height: 480, mm_per_px: 0.3, ..Default::default() };
        publisher.send(&header, &pixels).unwrap();
        let mut got = Vec::new();
        let n = subscriber.drain(|h, px| got.push((*h, px.to_vec()))).unwrap();
        assert_eq!(n, 1);
        assert_eq!(got[0].0, header);
        assert_eq!(got[0].1, pixels);
        let e = publisher.send(&FrameHeader { width: 10, height: 10, ..header }, &pixels).unwrap_err();
        assert!(e.to_string().contains("10×10"), "{e}");
    }
}
