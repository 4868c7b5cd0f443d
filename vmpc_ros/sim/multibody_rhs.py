"""The right-hand side of CommonRoad's multi-body model, fast: `vehicle_dynamics_mb` of
commonroad-vehicle-models 3.0.2 with its parameters bound once.

`make_rhs(p)` returns `rhs(x, u)` that computes what `vehicle_dynamics_mb(x, u, p)` computes for
the same `p` (the model's equations: vehicle_dynamics_mb.py and utils/tire_model.py of that
library; the states and parameters: vmpc_ros.sim.multibody), with the same floating-point
operations in the same order, so its results are the library's to the last bit
(test_multibody.py compares them on random states). What makes it about twice as fast: the
parameters are closure variables instead of attribute look-ups on nested namespaces, the 29
states are unpacked once, the sines and cosines of the steering, roll and unsprung roll angles
are computed once, and the Magic Formula's constant terms are bound per tire function.
Below a longitudinal speed of 0.1 m/s (the library's kinematic branch) it calls the library.
Like the library, it sets a negative wheel speed in `x` to 0 (and its derivative).

Equations (Pacejka's Magic Formula, as tire_model.py; turn slip neglected, scaling factors 1):
    F0_x = D_x sin(C_x atan(B_x k - E_x (B_x k - atan(B_x k))) + S_vx),  k = -s + p_hx1
    F0_y = D_y sin(C_y atan(B_y a_y - E_y (B_y a_y - atan(B_y a_y)))) + S_vy
    F_x  = F0_x / cos(C_xa atan(B_xa S_hxa - ...)) * cos(C_xa atan(B_xa a_s - ...))  (combined)
    F_y  = F0_y / cos(C_yk atan(B_yk S_hyk - ...)) * cos(C_yk atan(B_yk k_s - ...)) + S_vyk
"""

from __future__ import annotations

from math import atan, cos, fabs, sin, sqrt
from types import SimpleNamespace
from typing import Callable, Sequence

from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

g = 9.81  # m/s^2, the library's


def make_rhs(p: SimpleNamespace) -> Callable[[list, Sequence[float]], list]:
    """rhs(x, u) = vehicle_dynamics_mb(x, u, p) for these parameters (module docstring)."""
    (D_f, D_r, E_f, E_r, I_Phi_s, I_uf, I_ur, I_xz_s, I_y_s, I_y_w, I_z, K_lt, K_rad, K_ras,
     K_sdf, K_sdr, K_sf, K_sr, K_tsf, K_tsr, K_zt, R_w, T_f, T_r, T_sb, T_se, a, b, h_raf,
     h_rar, h_s, m, m_s, m_uf, m_ur) = (
        p.D_f, p.D_r, p.E_f, p.E_r, p.I_Phi_s, p.I_uf, p.I_ur, p.I_xz_s, p.I_y_s, p.I_y_w,
        p.I_z, p.K_lt, p.K_rad, p.K_ras, p.K_sdf, p.K_sdr, p.K_sf, p.K_sr, p.K_tsf, p.K_tsr,
        p.K_zt, p.R_w, p.T_f, p.T_r, p.T_sb, p.T_se, p.a, p.b, p.h_raf, p.h_rar, p.h_s, p.m,
        p.m_s, p.m_uf, p.m_ur)
    t, st, lo = p.tire, p.steering, p.longitudinal
    s_min, s_max, s_vmin, s_vmax = st.min, st.max, st.v_min, st.v_max
    l_vmin, l_vmax, l_vswitch, l_amax = lo.v_min, lo.v_max, lo.v_switch, lo.a_max
    p_hx1, p_vx1, p_dx1, p_dx3 = t.p_hx1, t.p_vx1, t.p_dx1, t.p_dx3
    p_cx1, p_ex1, p_kx1 = t.p_cx1, t.p_ex1, t.p_kx1
    p_hy1, p_hy3, p_vy1, p_vy3 = t.p_hy1, t.p_hy3, t.p_vy1, t.p_vy3
    p_dy1, p_dy3, p_cy1, p_ey1, p_ky1 = t.p_dy1, t.p_dy3, t.p_cy1, t.p_ey1, t.p_ky1
    r_hx1, r_bx1, r_bx2, r_cx1, r_ex1 = t.r_hx1, t.r_bx1, t.r_bx2, t.r_cx1, t.r_ex1
    r_hy1, r_by1, r_by2, r_by3, r_cy1, r_ey1 = t.r_hy1, t.r_by1, t.r_by2, t.r_by3, t.r_cy1, t.r_ey1
    r_vy1, r_vy3, r_vy4, r_vy5, r_vy6 = t.r_vy1, t.r_vy3, t.r_vy4, t.r_vy5, t.r_vy6

    def _steering(steering_angle, steering_velocity):
        if (steering_angle <= s_min and steering_velocity <= 0) or \
                (steering_angle >= s_max and steering_velocity >= 0):
            steering_velocity = 0
        elif steering_velocity <= s_vmin:
            steering_velocity = s_vmin
        elif steering_velocity >= s_vmax:
            steering_velocity = s_vmax
        return steering_velocity

    def _acceleration(velocity, acceleration):
        if velocity > l_vswitch:
            pos_limit = l_amax * l_vswitch / velocity
        else:
            pos_limit = l_amax
        if (velocity <= l_vmin and acceleration <= 0) or (velocity >= l_vmax and acceleration >= 0):
            acceleration = 0
        elif acceleration <= -l_amax:
            acceleration = -l_amax
        elif acceleration >= pos_limit:
            acceleration = pos_limit
        return acceleration

    def _long(kappa, gamma, F_z):
        kappa_x = -kappa + p_hx1
        D_x = p_dx1 * (1 - p_dx3 * gamma ** 2) * F_z
        B_x = F_z * p_kx1 / (p_cx1 * D_x)
        return D_x * sin(p_cx1 * atan(B_x * kappa_x - p_ex1 * (B_x * kappa_x - atan(B_x * kappa_x)))
                         + F_z * p_vx1)

    def _lat(alpha, gamma, F_z):
        sg = 1 if gamma > 0 else (-1 if gamma < 0 else 0)
        alpha_y = alpha + sg * (p_hy1 + p_hy3 * fabs(gamma))
        mu_y = p_dy1 * (1 - p_dy3 * gamma ** 2)
        D_y = mu_y * F_z
        B_y = F_z * p_ky1 / (p_cy1 * D_y)
        B_a = B_y * alpha_y
        F_y = D_y * sin(p_cy1 * atan(B_a - p_ey1 * (B_a - atan(B_a)))) \
            + sg * F_z * (p_vy1 + p_vy3 * fabs(gamma))
        return F_y, mu_y

    def _long_comb(kappa, alpha, F0_x):
        alpha_s = alpha + r_hx1
        B = r_bx1 * cos(atan(r_bx2 * kappa))
        D = F0_x / (cos(r_cx1 * atan(B * r_hx1 - r_ex1 * (B * r_hx1 - atan(B * r_hx1)))))
        return D * cos(r_cx1 * atan(B * alpha_s - r_ex1 * (B * alpha_s - atan(B * alpha_s))))

    def _lat_comb(kappa, alpha, gamma, mu_y, F_z, F0_y):
        kappa_s = kappa + r_hy1
        B = r_by1 * cos(atan(r_by2 * (alpha - r_by3)))
        D = F0_y / (cos(r_cy1 * atan(B * r_hy1 - r_ey1 * (B * r_hy1 - atan(B * r_hy1)))))
        D_v = mu_y * F_z * (r_vy1 + r_vy3 * gamma) * cos(atan(r_vy4 * alpha))
        S_v = D_v * sin(r_vy5 * atan(r_vy6 * kappa))
        return D * cos(r_cy1 * atan(B * kappa_s - r_ey1 * (B * kappa_s - atan(B * kappa_s)))) + S_v

    def rhs(x, uInit):
        if abs(x[3]) < 0.1:
            return vehicle_dynamics_mb(x, uInit, p)
        u_steer, u_accel = uInit
        (x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12, x13, x14, x15, x16, x17,
         x18, x19, x20, x21, x22, x23, x24, x25, x26, x27, x28) = x
        u = (_steering(x2, u_steer), _acceleration(x3, u_accel))
        beta = atan(x10/x3)
        c2, s2, c6, s6 = cos(x2), sin(x2), cos(x6), sin(x6)
        c13, s13, c18, s18 = cos(x13), sin(x13), cos(x18), sin(x18)
        vel = sqrt(x3**2 + x10**2)
        F_z_LF = (x16 + R_w*(c13 - 1) - 0.5*T_f*s13)*K_zt
        F_z_RF = (x16 + R_w*(c13 - 1) + 0.5*T_f*s13)*K_zt
        F_z_LR = (x21 + R_w*(c18 - 1) - 0.5*T_r*s18)*K_zt
        F_z_RR = (x21 + R_w*(c18 - 1) + 0.5*T_r*s18)*K_zt
        u_w_lf = (x3 + 0.5*T_f*x5)*c2 + (x10 + a*x5)*s2
        u_w_rf = (x3 - 0.5*T_f*x5)*c2 + (x10 + a*x5)*s2
        u_w_lr = x3 + 0.5*T_r*x5
        u_w_rr = x3 - 0.5*T_r*x5
        if u_w_lf < 0.0:
            u_w_lf *= 0
        if u_w_rf < 0.0:
            u_w_rf *= 0
        if u_w_lr < 0.0:
            u_w_lr *= 0
        if u_w_rr < 0.0:
            u_w_rr *= 0
        s_lf = 1 - R_w*x23/u_w_lf
        s_rf = 1 - R_w*x24/u_w_rf
        s_lr = 1 - R_w*x25/u_w_lr
        s_rr = 1 - R_w*x26/u_w_rr
        alpha_LF = atan((x10 + a*x5 - x14*(R_w - x16))/(x3 + 0.5*T_f*x5)) - x2
        alpha_RF = atan((x10 + a*x5 - x14*(R_w - x16))/(x3 - 0.5*T_f*x5)) - x2
        alpha_LR = atan((x10 - b*x5 - x19*(R_w - x21))/(x3 + 0.5*T_r*x5))
        alpha_RR = atan((x10 - b*x5 - x19*(R_w - x21))/(x3 - 0.5*T_r*x5))
        z_SLF = (h_s - R_w + x16 - x11)/c6 - h_s + R_w + a*x8 + 0.5*(x6 - x13)*T_f
        z_SRF = (h_s - R_w + x16 - x11)/c6 - h_s + R_w + a*x8 - 0.5*(x6 - x13)*T_f
        z_SLR = (h_s - R_w + x21 - x11)/c6 - h_s + R_w - b*x8 + 0.5*(x6 - x18)*T_r
        z_SRR = (h_s - R_w + x21 - x11)/c6 - h_s + R_w - b*x8 - 0.5*(x6 - x18)*T_r
        dz_SLF = x17 - x12 + a*x9 + 0.5*(x7 - x14)*T_f
        dz_SRF = x17 - x12 + a*x9 - 0.5*(x7 - x14)*T_f
        dz_SLR = x22 - x12 - b*x9 + 0.5*(x7 - x19)*T_r
        dz_SRR = x22 - x12 - b*x9 - 0.5*(x7 - x19)*T_r
        gamma_LF = x6 + D_f*z_SLF + E_f*(z_SLF)**2
        gamma_RF = x6 - D_f*z_SRF - E_f*(z_SRF)**2
        gamma_LR = x6 + D_r*z_SLR + E_r*(z_SLR)**2
        gamma_RR = x6 - D_r*z_SRR - E_r*(z_SRR)**2
        F0_x_LF = _long(s_lf, gamma_LF, F_z_LF)
        F0_x_RF = _long(s_rf, gamma_RF, F_z_RF)
        F0_x_LR = _long(s_lr, gamma_LR, F_z_LR)
        F0_x_RR = _long(s_rr, gamma_RR, F_z_RR)
        F0_y_LF, mu_y_LF = _lat(alpha_LF, gamma_LF, F_z_LF)
        F0_y_RF, mu_y_RF = _lat(alpha_RF, gamma_RF, F_z_RF)
        F0_y_LR, mu_y_LR = _lat(alpha_LR, gamma_LR, F_z_LR)
        F0_y_RR, mu_y_RR = _lat(alpha_RR, gamma_RR, F_z_RR)
        F_x_LF = _long_comb(s_lf, alpha_LF, F0_x_LF)
        F_x_RF = _long_comb(s_rf, alpha_RF, F0_x_RF)
        F_x_LR = _long_comb(s_lr, alpha_LR, F0_x_LR)
        F_x_RR = _long_comb(s_rr, alpha_RR, F0_x_RR)
        F_y_LF = _lat_comb(s_lf, alpha_LF, gamma_LF, mu_y_LF, F_z_LF, F0_y_LF)
        F_y_RF = _lat_comb(s_rf, alpha_RF, gamma_RF, mu_y_RF, F_z_RF, F0_y_RF)
        F_y_LR = _lat_comb(s_lr, alpha_LR, gamma_LR, mu_y_LR, F_z_LR, F0_y_LR)
        F_y_RR = _lat_comb(s_rr, alpha_RR, gamma_RR, mu_y_RR, F_z_RR, F0_y_RR)
        delta_z_f = h_s - R_w + x16 - x11
        delta_z_r = h_s - R_w + x21 - x11
        delta_phi_f = x6 - x13
        delta_phi_r = x6 - x18
        dot_delta_phi_f = x7 - x14
        dot_delta_phi_r = x7 - x19
        dot_delta_z_f = x17 - x12
        dot_delta_z_r = x22 - x12
        dot_delta_y_f = x10 + a*x5 - x15
        dot_delta_y_r = x10 - b*x5 - x20
        delta_f = delta_z_f*s6 - x27*c6 - (h_raf - R_w)*sin(delta_phi_f)
        delta_r = delta_z_r*s6 - x28*c6 - (h_rar - R_w)*sin(delta_phi_r)
        dot_delta_f = (delta_z_f*c6 + x27*s6)*x7 + dot_delta_z_f*s6 - dot_delta_y_f*c6 \
            - (h_raf - R_w)*cos(delta_phi_f)*dot_delta_phi_f
        dot_delta_r = (delta_z_r*c6 + x28*s6)*x7 + dot_delta_z_r*s6 - dot_delta_y_r*c6 \
            - (h_rar - R_w)*cos(delta_phi_r)*dot_delta_phi_r
        F_RAF = delta_f*K_ras + dot_delta_f*K_rad
        F_RAR = delta_r*K_ras + dot_delta_r*K_rad
        F_SLF = m_s*g*b/(2*(a+b)) - z_SLF*K_sf - dz_SLF*K_sdf + (x6 - x13)*K_tsf/T_f
        F_SRF = m_s*g*b/(2*(a+b)) - z_SRF*K_sf - dz_SRF*K_sdf - (x6 - x13)*K_tsf/T_f
        F_SLR = m_s*g*a/(2*(a+b)) - z_SLR*K_sr - dz_SLR*K_sdr + (x6 - x18)*K_tsr/T_r
        F_SRR = m_s*g*a/(2*(a+b)) - z_SRR*K_sr - dz_SRR*K_sdr - (x6 - x18)*K_tsr/T_r
        sumX = F_x_LR + F_x_RR + (F_x_LF + F_x_RF)*c2 - (F_y_LF + F_y_RF)*s2
        sumN = (F_y_LF + F_y_RF)*a*c2 + (F_x_LF + F_x_RF)*a*s2 \
               + (F_y_RF - F_y_LF)*0.5*T_f*s2 + (F_x_LF - F_x_RF)*0.5*T_f*c2 \
               + (F_x_LR - F_x_RR)*0.5*T_r - (F_y_LR + F_y_RR)*b
        sumY_s = (F_RAF + F_RAR)*c6 + (F_SLF + F_SLR + F_SRF + F_SRR)*s6
        sumL = 0.5*F_SLF*T_f + 0.5*F_SLR*T_r - 0.5*F_SRF*T_f - 0.5*F_SRR*T_r \
               - F_RAF/c6*(h_s - x11 - R_w + x16 - (h_raf - R_w)*c13) \
               - F_RAR/c6*(h_s - x11 - R_w + x21 - (h_rar - R_w)*c18)
        sumZ_s = (F_SLF + F_SLR + F_SRF + F_SRR)*c6 - (F_RAF + F_RAR)*s6
        sumM_s = a*(F_SLF + F_SRF) - b*(F_SLR + F_SRR) + ((F_x_LF + F_x_RF)*c2 \
               - (F_y_LF + F_y_RF)*s2 + F_x_LR + F_x_RR)*(h_s - x11)
        sumL_uf = 0.5*F_SRF*T_f - 0.5*F_SLF*T_f - F_RAF*(h_raf - R_w) \
                  + F_z_LF*(R_w*s13 + 0.5*T_f*c13 - K_lt*F_y_LF) \
                  - F_z_RF*(-R_w*s13 + 0.5*T_f*c13 + K_lt*F_y_RF) \
                  - ((F_y_LF + F_y_RF)*c2 + (F_x_LF + F_x_RF)*s2)*(R_w - x16)
        sumL_ur = 0.5*F_SRR*T_r - 0.5*F_SLR*T_r - F_RAR*(h_rar - R_w) \
                  + F_z_LR*(R_w*s18 + 0.5*T_r*c18 - K_lt*F_y_LR) \
                  - F_z_RR*(-R_w*s18 + 0.5*T_r*c18 + K_lt*F_y_RR) \
                  - (F_y_LR + F_y_RR)*(R_w - x21)
        sumZ_uf = F_z_LF + F_z_RF + F_RAF*s6 - (F_SLF + F_SRF)*c6
        sumZ_ur = F_z_LR + F_z_RR + F_RAR*s6 - (F_SLR + F_SRR)*c6
        sumY_uf = (F_y_LF + F_y_RF)*c2 + (F_x_LF + F_x_RF)*s2 \
                  - F_RAF*c6 - (F_SLF + F_SRF)*s6
        sumY_ur = (F_y_LR + F_y_RR) \
                  - F_RAR*c6 - (F_SLR + F_SRR)*s6
        f = [cos(beta + x4)*vel, sin(beta + x4)*vel, u[0], 1/m*sumX + x5*x10, x5,
             1/(I_z - (I_xz_s)**2/I_Phi_s)*(sumN + I_xz_s/I_Phi_s*sumL)]
        f.append(x7)
        f.append(1/(I_Phi_s - (I_xz_s)**2/I_z)*(I_xz_s/I_z*sumN + sumL))
        f.append(x9)
        f.append(1/I_y_s*sumM_s)
        f.append(1/m_s*sumY_s - x5*x3)
        f.append(x12)
        f.append(g - 1/m_s*sumZ_s)
        f.append(x14)
        f.append(1/I_uf*sumL_uf)
        f.append(1/m_uf*sumY_uf - x5*x3)
        f.append(x17)
        f.append(g - 1/m_uf*sumZ_uf)
        f.append(x19)
        f.append(1/I_ur*sumL_ur)
        f.append(1/m_ur*sumY_ur - x5*x3)
        f.append(x22)
        f.append(g - 1/m_ur*sumZ_ur)
        if u[1]>0:
            T_B = 0.0
            T_E = m*R_w*u[1]
        else:
            T_B = m*R_w*u[1]
            T_E = 0.
        f.append(1/I_y_w*(-R_w*F_x_LF + 0.5*T_sb*T_B + 0.5*T_se*T_E))
        f.append(1/I_y_w*(-R_w*F_x_RF + 0.5*T_sb*T_B + 0.5*T_se*T_E))
        f.append(1/I_y_w*(-R_w*F_x_LR + 0.5*(1-T_sb)*T_B + 0.5*(1-T_se)*T_E))
        f.append(1/I_y_w*(-R_w*F_x_RR + 0.5*(1-T_sb)*T_B + 0.5*(1-T_se)*T_E))
        for i in range(23, 27):
            if x[i] < 0.0:
                x[i] = 0.0
                f[i] = 0.0
        f.append(dot_delta_y_f)
        f.append(dot_delta_y_r)
        return f

    return rhs
