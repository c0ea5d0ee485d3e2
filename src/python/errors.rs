//! The crate's error enum as Python exceptions: bad input is `ValueError` (or `TypeError`
//! from the argument converters), I/O `OSError`, the rest `StereoVOError` subclasses.

use super::*;

create_exception!(
    stereovo_rs,
    StereoVOError,
    PyRuntimeError,
    "Base class of stereovo's own errors."
);
create_exception!(
    stereovo_rs,
    EstimationError,
    StereoVOError,
    "Motion could not be estimated."
);
create_exception!(
    stereovo_rs,
    ParseError,
    StereoVOError,
    "A calibration or trajectory file could not be parsed."
);
create_exception!(
    stereovo_rs,
    ImageDecodeError,
    StereoVOError,
    "An image file could not be decoded."
);

create_exception!(
    stereovo_rs,
    BagError,
    StereoVOError,
    "A ROS bag or MCAP file could not be read as a stereo recording."
);

pub(super) fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::InvalidImage(_)
        | Error::InvalidCalibration(_)
        | Error::InvalidParameter { .. }
        | Error::InvalidInput(_) => PyValueError::new_err(msg),
        Error::Parse { .. } => ParseError::new_err(msg),
        Error::Io { .. } => PyOSError::new_err(msg),
        Error::ImageDecode { .. } => ImageDecodeError::new_err(msg),
        Error::Bag { .. } => BagError::new_err(msg),
        Error::Estimation(_) => EstimationError::new_err(msg),
    }
}

pub(super) trait IntoPyResult<T> {
    fn py(self) -> PyResult<T>;
}
impl<T> IntoPyResult<T> for crate::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}
