//! beaconforage._core: the Python face of forage-sim. Thin by design: convert arguments,
//! call the engine, convert back. The API is documented once, in `_core.pyi`.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use forage_sim::{Scenario, COLUMNS};

/// One run of a scenario with a seed.
#[pyclass(module = "beaconforage._core")]
struct Simulation {
    inner: forage_sim::Simulation,
}

#[pymethods]
impl Simulation {
    #[new]
    fn new(scenario: &Bound<'_, PyDict>, seed: u64) -> PyResult<Self> {
        let scenario: Scenario = pythonize::depythonize(scenario)
            .map_err(|e| PyValueError::new_err(format!("scenario does not match the core's schema: {e}")))?;
        let inner = forage_sim::Simulation::new(&scenario, seed).map_err(|e| PyValueError::new_err(e.0))?;
        Ok(Simulation { inner })
    }

    /// Run up to `steps` more steps, without the GIL.
    fn advance(&mut self, py: Python<'_>, steps: u64) {
        let inner = &mut self.inner;
        py.detach(|| inner.advance(steps));
    }

    #[getter]
    fn step(&self) -> u64 {
        self.inner.step_count()
    }

    #[getter]
    fn total_steps(&self) -> u64 {
        self.inner.total_steps()
    }

    #[getter]
    fn finished(&self) -> bool {
        self.inner.finished()
    }

    /// The measurement series as columns, in `MEASUREMENT_COLUMNS` order.
    fn measurements<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let rows = self.inner.measurements();
        let columns = PyDict::new(py);
        for (k, name) in COLUMNS.iter().enumerate() {
            let values: Vec<u64> = rows.iter().map(|row| row.values()[k]).collect();
            columns.set_item(name, values)?;
        }
        Ok(columns)
    }
}

#[pymodule]
fn _core(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_class::<Simulation>()?;
    module.add("MEASUREMENT_COLUMNS", COLUMNS.to_vec())?;
    Ok(())
}
