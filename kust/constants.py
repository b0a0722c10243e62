"""Physical and problem constants (km, s, kg, N; epochs in MJD).

Values are those of the GTOC4 problem statement (the GTOC4 problem statement, Petropoulos 2009).
"""

MU_SUN = 1.32712440018e11
"""Sun gravitational parameter, km^3/s^2."""
AU = 1.49597870691e8
"""Astronomical unit, km."""
DAY = 86400.0
"""Day, s."""
YEAR = 365.25
"""Year, days."""
G0 = 9.80665
"""Standard gravity, m/s^2."""

# GTOC4 spacecraft and rules
GTOC4_TMAX_N = 0.135
GTOC4_ISP_S = 3000.0
GTOC4_C_KMS = GTOC4_ISP_S * G0 / 1000.0
"""Exhaust velocity c = Isp * g0, km/s."""
GTOC4_M0_KG = 1500.0
GTOC4_MDRY_KG = 500.0
GTOC4_VINF_MAX_KMS = 4.0
GTOC4_LAUNCH_MIN_MJD = 57023.0
GTOC4_LAUNCH_MAX_MJD = 61041.0
GTOC4_MAX_DURATION_DAYS = 3652.5
GTOC4_POS_TOL_KM = 1000.0
GTOC4_VEL_TOL_KMS = 1.0e-3

# Earth, J2000 heliocentric ecliptic, epoch 54000 MJD (a in AU, angles in degrees)
EARTH_ELEMENTS = {
    "epoch_mjd": 54000.0,
    "a_au": 0.999988049532578,
    "e": 1.671681163160e-2,
    "i_deg": 0.8854353079654e-3,
    "lan_deg": 175.40647696473,
    "argp_deg": 287.61577546182,
    "m_deg": 257.60683707535,
}
