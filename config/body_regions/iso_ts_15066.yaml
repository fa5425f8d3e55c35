# Body-region presets for human obstacles (energy_safety_controller.body_regions).
#
# Per region: the quasi-static force limit F_qs [N] (ISO/TS 15066:2016, Annex A, Table A.2: the
# lowest value over the region's body-model locations), the effective spring constant K [N/mm]
# and the effective mass m_H [kg] (Table A.3), and the transient-contact factor (A.3.2: transient
# limits are twice the quasi-static ones; head regions are kept at 1 here, since the TS does not
# give transient values for them — a conservative choice of ours, not the TS's).
#
# Derived in code, one formula (body_regions.transient_energy_limit):
#   F_t = factor · F_qs,   E = F_t² / (2 K)      [J]
#
# Transcribed from ISO/TS 15066:2016 Tables A.2 and A.3. Check them against your licensed copy
# before using these presets in a risk assessment; they are a starting point, not a certification.
source: "ISO/TS 15066:2016, Annex A, Table A.2 (F_qs) and Table A.3 (K, m_H); factor: A.3.2"
regions:
  skull_forehead:  {F_qs_N: 130, K_N_per_mm: 150, m_H_kg: 4.4, transient_factor: 1, source: "Table A.2 1.1 / Table A.3 skull and forehead"}
  face:            {F_qs_N: 65,  K_N_per_mm: 75,  m_H_kg: 4.4, transient_factor: 1, source: "Table A.2 1.2 / Table A.3 face"}
  neck:            {F_qs_N: 150, K_N_per_mm: 50,  m_H_kg: 1.2, transient_factor: 2, source: "Table A.2 1.3 / Table A.3 neck"}
  back_shoulders:  {F_qs_N: 210, K_N_per_mm: 35,  m_H_kg: 40,  transient_factor: 2, source: "Table A.2 2.1 / Table A.3 back and shoulders"}
  chest:           {F_qs_N: 140, K_N_per_mm: 25,  m_H_kg: 40,  transient_factor: 2, source: "Table A.2 2.2 / Table A.3 chest"}
  abdomen:         {F_qs_N: 110, K_N_per_mm: 10,  m_H_kg: 40,  transient_factor: 2, source: "Table A.2 2.3 / Table A.3 abdomen"}
  pelvis:          {F_qs_N: 180, K_N_per_mm: 25,  m_H_kg: 40,  transient_factor: 2, source: "Table A.2 2.4 / Table A.3 pelvis"}
  upper_arm_elbow: {F_qs_N: 150, K_N_per_mm: 30,  m_H_kg: 3,   transient_factor: 2, source: "Table A.2 3.1 / Table A.3 upper arms and elbow joints"}
  lower_arm_wrist: {F_qs_N: 160, K_N_per_mm: 40,  m_H_kg: 2,   transient_factor: 2, source: "Table A.2 3.2 / Table A.3 lower arms and wrist joints"}
  hand_fingers:    {F_qs_N: 140, K_N_per_mm: 75,  m_H_kg: 0.6, transient_factor: 2, source: "Table A.2 4.1 / Table A.3 hands and fingers"}
  thigh_knee:      {F_qs_N: 220, K_N_per_mm: 50,  m_H_kg: 75,  transient_factor: 2, source: "Table A.2 5.1 / Table A.3 thighs and knees"}
  lower_leg:       {F_qs_N: 130, K_N_per_mm: 60,  m_H_kg: 75,  transient_factor: 2, source: "Table A.2 5.2 / Table A.3 lower legs"}
