//! Fitting the GPU NeRF to an adapter: the hash table is the only large
//! state, so its size `2^T` per level is chosen from the adapter's limits.
//! The GPU keeps 20 bytes a parameter (value, gradient, fixed-point
//! gradient for table entries, Adam's two moments), and the largest single
//! binding is the moments buffer (8 bytes a parameter), which must fit
//! `max_storage_buffer_binding_size` (128 MiB in wgpu's downlevel defaults
//! and WebGPU's, 2 GiB on lavapipe).

use crate::error::{Error, Result};
use crate::gpu::AdapterReport;
use crate::nerf::hash_grid::{HashGridOptions, FEATURES_PER_LEVEL};

/// Bytes of GPU state per parameter: value, gradient, fixed-point gradient, Adam (m, v).
pub const STATE_BYTES_PER_PARAM: u64 = 4 + 4 + 4 + 8;
/// The largest table tried (instant-ngp's default); smaller ones down to 2^12.
pub const MAX_LOG2_TABLE_SIZE: u32 = 19;
const MIN_LOG2_TABLE_SIZE: u32 = 12;
/// Parameters of both MLPs (density E x 64 + 64 x 16, colour 32 x 64 + 64 x 64 + 64 x 3).
fn mlp_params(levels: usize) -> u64 {
    (levels * FEATURES_PER_LEVEL * 64 + 64 * 16 + 32 * 64 + 64 * 64 + 64 * 3) as u64
}

/// Hash-table parameters of a grid, computed as `HashGrid::new` lays it out.
pub fn table_params(grid: &HashGridOptions) -> u64 {
    let scale = grid.level_scale();
    let hashed = 1u64 << grid.log2_table_size;
    (0..grid.levels)
        .map(|l| {
            let res = ((grid.base_resolution as f64 * scale.powi(l as i32) + 1e-6).floor() as u32)
                .clamp(grid.base_resolution, grid.finest_resolution) as u64;
            (res + 1).pow(3).min(hashed)
        })
        .sum::<u64>()
        * FEATURES_PER_LEVEL as u64
}

/// The table size picked for an adapter, and why it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct TableChoice {
    pub log2_table_size: u32,
    pub params: u64,
    pub state_bytes: u64,
    pub largest_binding: u64,
    pub binding_limit: u64,
}

impl std::fmt::Display for TableChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "hash table 2^{} entries a level: {} parameters, {:.1} MiB of GPU state, largest binding {:.1} of {} MiB",
            self.log2_table_size,
            self.params,
            self.state_bytes as f64 / (1 << 20) as f64,
            self.largest_binding as f64 / (1 << 20) as f64,
            self.binding_limit >> 20
        )
    }
}

/// The largest `T`, at most `grid.log2_table_size` and
/// [`MAX_LOG2_TABLE_SIZE`], whose GPU state fits `budget_bytes` and whose
/// largest buffer fits the adapter's binding limit.
pub fn choose_table_size(report: &AdapterReport, grid: &HashGridOptions, budget_bytes: u64) -> Result<TableChoice> {
    let binding_limit = report.max_storage_buffer_binding_size.min(report.max_buffer_size);
    for log2 in (MIN_LOG2_TABLE_SIZE..=grid.log2_table_size.min(MAX_LOG2_TABLE_SIZE)).rev() {
        let params = table_params(&HashGridOptions { log2_table_size: log2, ..grid.clone() }) + mlp_params(grid.levels);
        let largest_binding = params * 8;
        let state_bytes = params * STATE_BYTES_PER_PARAM;
        if largest_binding <= binding_limit && state_bytes <= budget_bytes {
            return Ok(TableChoice { log2_table_size: log2, params, state_bytes, largest_binding, binding_limit });
        }
    }
    Err(Error::Gpu {
        detail: format!(
            "even a 2^{MIN_LOG2_TABLE_SIZE} hash table does not fit {} MiB of GPU memory with this adapter's {} MiB binding limit; train on the CPU",
            budget_bytes >> 20,
            binding_limit >> 20
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::hash_grid::HashGrid;

    fn report(binding_mib: u64) -> AdapterReport {
        AdapterReport {
            name: "test".into(),
            backend: "none".into(),
            device_type: "Cpu".into(),
            is_software: true,
            max_buffer_size: 256 << 20,
            max_storage_buffer_binding_size: binding_mib << 20,
            max_compute_workgroups_per_dimension: 65535,
        }
    }

    #[test]
    fn table_params_match_the_hash_grid_layout() {
        for options in [
            HashGridOptions::default(),
            HashGridOptions { levels: 8, log2_table_size: 14, base_resolution: 4, finest_resolution: 96 },
        ] {
            assert_eq!(table_params(&options), HashGrid::new(&options, 1).unwrap().num_params() as u64);
        }
    }

    #[test]
    fn the_choice_follows_the_binding_limit_and_the_budget() {
        let wish = HashGridOptions { log2_table_size: 19, ..Default::default() };
        // Downlevel defaults (128 MiB bindings) and a generous budget: 16 levels of
        // 2^19 need 12.8M parameters, 103 MiB of moments: fits.
        let roomy = choose_table_size(&report(128), &wish, 1 << 30).unwrap();
        assert_eq!(roomy.log2_table_size, 19);
        assert!(roomy.largest_binding <= 128 << 20);
        // A 64 MB budget (the CPU's, issue 7): 2^17 needs 66 MB of GPU state, 2^16 fits.
        let tab = choose_table_size(&report(128), &wish, 64_000_000).unwrap();
        assert_eq!(tab.log2_table_size, 16, "{tab}");
        // A tight 16 MiB binding limit shrinks the table further.
        let tight = choose_table_size(&report(16), &wish, 1 << 30).unwrap();
        assert!(tight.log2_table_size < 17 && tight.largest_binding <= 16 << 20, "{tight}");
        // And a limit nothing fits in is an error, not a panic.
        assert!(choose_table_size(&report(0), &wish, 1 << 30).is_err());
    }
}
