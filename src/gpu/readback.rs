//! Copying GPU buffers back to the CPU, the same code natively (where we
//! poll the device) and in the browser (where the event loop resolves the
//! map), as a future either way.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};

use crate::error::{Error, Result};

#[derive(Default)]
struct Slot {
    result: Option<std::result::Result<(), wgpu::BufferAsyncError>>,
    waker: Option<Waker>,
}

struct MapFuture(Arc<Mutex<Slot>>);

impl Future for MapFuture {
    type Output = std::result::Result<(), wgpu::BufferAsyncError>;
    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        let mut slot = self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        match slot.result.take() {
            Some(result) => Poll::Ready(result),
            None => {
                slot.waker = Some(cx.waker().clone());
                Poll::Pending
            }
        }
    }
}

/// Copies `size` bytes of `source` (which needs COPY_SRC) into a fresh
/// mappable buffer and returns them.
pub async fn read_buffer(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    source: &wgpu::Buffer,
    size: u64,
) -> Result<Vec<u8>> {
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback staging"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
    encoder.copy_buffer_to_buffer(source, 0, &staging, 0, size);
    queue.submit([encoder.finish()]);
    map_and_copy(device, &staging).await
}

/// Maps a MAP_READ buffer, copies its bytes out and unmaps it.
pub async fn map_and_copy(device: &wgpu::Device, staging: &wgpu::Buffer) -> Result<Vec<u8>> {
    let slot = Arc::new(Mutex::new(Slot::default()));
    let callback_slot = slot.clone();
    staging.map_async(wgpu::MapMode::Read, .., move |result| {
        let mut slot = callback_slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        slot.result = Some(result);
        if let Some(waker) = slot.waker.take() {
            waker.wake();
        }
    });
    #[cfg(not(target_arch = "wasm32"))]
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|err| Error::Gpu { detail: format!("waiting for the GPU failed: {err}") })?;
    #[cfg(target_arch = "wasm32")]
    let _ = device;
    MapFuture(slot).await.map_err(|err| Error::Gpu { detail: format!("reading results back failed: {err}") })?;
    let bytes = staging
        .get_mapped_range(..)
        .map_err(|err| Error::Gpu { detail: format!("reading results back failed: {err}") })?
        .to_vec();
    staging.unmap();
    Ok(bytes)
}
