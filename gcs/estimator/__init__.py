"""Pure-numpy estimation core (no I/O): FTR, derivatives, multisine design, RLS, change
detection, time-to-accuracy forecasts. The names below are the public API; modules hold
the details."""

from gcs.estimator.accuracy import AccuracyPredictor as AccuracyPredictor
from gcs.estimator.accuracy import TermPrediction as TermPrediction
from gcs.estimator.actuator import Actuator as Actuator
from gcs.estimator.change import ChangeDetectingEstimator as ChangeDetectingEstimator
from gcs.estimator.change import ChangeDetectorConfig as ChangeDetectorConfig
from gcs.estimator.change import ChangeEvent as ChangeEvent
from gcs.estimator.derivative import AlignedSample as AlignedSample
from gcs.estimator.ftr import FourierRegression as FourierRegression
from gcs.estimator.ftr import FtrConfig as FtrConfig
from gcs.estimator.ftr import FtrHistory as FtrHistory
from gcs.estimator.ftr import default_bins_hz as default_bins_hz
from gcs.estimator.ftr import ftr_batch as ftr_batch
from gcs.estimator.ftr import sidpac_config as sidpac_config
from gcs.estimator.model import PAPER_TRUTH as PAPER_TRUTH
from gcs.estimator.model import AxisEstimate as AxisEstimate
from gcs.estimator.model import AxisModel as AxisModel
from gcs.estimator.model import ModelParams as ModelParams
from gcs.estimator.model import RegressionModel as RegressionModel
from gcs.estimator.model import model_for as model_for
from gcs.estimator.model import plus_model as plus_model
from gcs.estimator.model import x_model as x_model
from gcs.estimator.multisine import MultisineDesign as MultisineDesign
from gcs.estimator.multisine import design_multisine as design_multisine
from gcs.estimator.preprocess import Preprocessor as Preprocessor
from gcs.estimator.preprocess import preprocess_record as preprocess_record
from gcs.estimator.rls import RecursiveLeastSquares as RecursiveLeastSquares
from gcs.estimator.rls import rls_batch as rls_batch
