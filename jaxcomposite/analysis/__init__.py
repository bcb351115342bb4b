"""Curve analysis (numpy, host side): units and normalisation, power-law fits and the stiffening
exponent, onset and crossings, the network regime and the granular branch, the prefactor
of the stiffening law and its matrix-stiffness exponent beta, ensemble averages
and bootstrap errors, and the fixed analysis convention of the stiffening exponent
(counted points, regime, window grid, plateau, common-schedule ensemble, bootstrap over
chains, verdict and the other readings; ``reproductions/power/CONVENTION.md``).
"""


from ._chains import chain_bootstrap as chain_bootstrap
from ._collapse import power_law_prefactor as power_law_prefactor
from ._collapse import Prefactor as Prefactor
from ._collapse import stiffness_exponent as stiffness_exponent
from ._collapse import StiffnessExponent as StiffnessExponent
from ._chains import ChainBootstrap as ChainBootstrap
from ._common_schedule import EnsembleCurve as EnsembleCurve
from ._common_schedule import schedule_mean as schedule_mean
from ._common_schedule import schedule_table as schedule_table
from ._common_schedule import ScheduleTable as ScheduleTable
from ._common_schedule import table_mean as table_mean
from ._convention import ConventionAlpha as ConventionAlpha
from ._convention import counted_points as counted_points
from ._convention import CountedPoints as CountedPoints
from ._convention import curve_exponent as curve_exponent
from ._convention import CurveExponent as CurveExponent
from ._convention import exponent_of_points as exponent_of_points
from ._convention import largest_window_slope as largest_window_slope
from ._convention import PAPER_ATOL as PAPER_ATOL
from ._convention import stiffening_regime as stiffening_regime
from ._convention import StiffeningRegime as StiffeningRegime
from ._convention import verdict as verdict
from ._convention import window_slopes as window_slopes
from ._convention import WindowSlopes as WindowSlopes
from ._ensemble import Bootstrap as Bootstrap
from ._ensemble import bootstrap as bootstrap
from ._ensemble import ensemble_mean as ensemble_mean
from ._ensemble import EnsembleMean as EnsembleMean
from ._ensemble import mean_sem as mean_sem
from ._ensemble import strain_average as strain_average
from ._ensemble import StrainAverage as StrainAverage
from ._onset import crossing_stress as crossing_stress
from ._onset import first_crossing as first_crossing
from ._onset import granular_branch as granular_branch
from ._onset import GranularBranch as GranularBranch
from ._onset import network_regime as network_regime
from ._onset import NetworkRegime as NetworkRegime
from ._onset import onset_strain as onset_strain
from ._onset import onset_stress as onset_stress
from ._onset import plateau_modulus as plateau_modulus
from ._plateau import find_plateau as find_plateau
from ._plateau import local_slope_grid as local_slope_grid
from ._plateau import LocalSlopes as LocalSlopes
from ._plateau import Plateau as Plateau
from ._powerlaw import alpha_in_window as alpha_in_window
from ._powerlaw import alpha_max as alpha_max
from ._powerlaw import alpha_windows as alpha_windows
from ._powerlaw import AlphaMax as AlphaMax
from ._powerlaw import AlphaWindows as AlphaWindows
from ._powerlaw import local_slopes as local_slopes
from ._powerlaw import power_law_fit as power_law_fit
from ._powerlaw import PowerLawFit as PowerLawFit
from ._readings import other_readings as other_readings
from ._readings import OtherReadings as OtherReadings
from ._readings import stress_binned as stress_binned
from ._units import CurveSummary as CurveSummary
from ._units import fit_beta as fit_beta
from ._units import fit_prefactor_32 as fit_prefactor_32
from ._units import G_P as G_P
from ._units import normalise as normalise
from ._units import NU_PS as NU_PS
from ._units import particle_shear_modulus as particle_shear_modulus
from ._units import summarise_curve as summarise_curve
from ._units import to_physical as to_physical
