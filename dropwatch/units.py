"""Every unit conversion in one place. Names carry their units; nothing else converts."""

UM_PER_M = 1e6
US_PER_S = 1e6
UM_PER_MM = 1e3


def um_per_us_to_m_s(v_um_per_us: float):
    """µm/µs to m/s (numerically 1:1, kept explicit so the unit is visible)."""
    return v_um_per_us * (US_PER_S / UM_PER_M)


def m_s_to_um_per_us(v_m_s: float):
    return v_m_s * (UM_PER_M / US_PER_S)


def us_to_s(t_us: float):
    return t_us / US_PER_S


def s_to_us(t_s: float):
    return t_s * US_PER_S


def mm_to_um(d_mm: float):
    return d_mm * UM_PER_MM


def um_to_mm(d_um: float):
    return d_um / UM_PER_MM


def um_to_m(d_um: float):
    return d_um / UM_PER_M


def m_s2_to_um_per_us2(a_m_s2: float):
    """m/s² to µm/µs² (gravity, 9.81 m/s², is 9.81e-6 µm/µs²)."""
    return a_m_s2 * (UM_PER_M / (US_PER_S * US_PER_S))


def mm_s_to_m_s(v_mm_s: float):
    return v_mm_s / UM_PER_MM
