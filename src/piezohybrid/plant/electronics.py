"""Layout of the electronics parameters the compiled loop reads (amplifier, ADC, DAC, sensor).

``elec`` is a flat float64 array indexed by the ``EL_*`` constants below, built
by :func:`piezohybrid.plant.twin.Twin.compile`. Units: volts, amperes, seconds.
The ADC's offset at time t is ``EL_ADC_OFFSET + EL_ADC_DRIFT * t + EL_ADC_BIAS`` [V] at its input:
the preset's constant offset, its slow drift [V/s] and the input bias current times the
resistance it flows through (ch5 eq 11: whatever the DCA integrates besides R_T i drifts it).
Events recorded by the loop are indexed by the ``EV_*`` constants.
"""
(EL_TS, EL_NSUB, EL_GAIN, EL_RAIL_LO, EL_RAIL_HI, EL_IN_LO, EL_IN_HI, EL_IPEAK, EL_IAVG,
 EL_AVG_ALPHA, EL_AMP_NOISE, EL_RT, EL_ADC_GAIN, EL_ADC_GAIN_NOM, EL_ADC_RANGE, EL_ADC_LSB,
 EL_ADC_NOISE, EL_ADC_OFFSET, EL_DAC_RANGE, EL_DAC_LSB, EL_SEN_NOISE, EL_SEN_RES, EL_TIMING,
 EL_SENSE_E, EL_ROW_X, EL_CURRENT_MODE, EL_NEAR_RAIL, EL_ADC_DRIFT, EL_ADC_BIAS) = range(29)
N_EL = 29

#: ADC sample timing: at the end of the previous interval (before the DAC update) or just after it.
TIMING_BEFORE_UPDATE = 0
TIMING_AFTER_UPDATE = 1

(EV_RAIL, EV_AMP_INPUT, EV_DAC_CLIP, EV_ADC_CLIP, EV_CURRENT_PEAK, EV_CURRENT_AVG,
 EV_NEAR_RAIL, EV_DRIVE_SAT) = range(8)
N_EV = 8
EVENT_KINDS = ("rail", "amp_input_clip", "dac_clip", "adc_clip", "current_limit",
               "current_average_limit", "near_rail", "drive_saturation")
EVENT_SIGNALS = ("v_amp", "dac", "dac", "vs_adc", "current", "current", "v_amp", "dac")

#: Columns of the record array the loop fills (one row per controller sample).
(REC_REF, REC_DAC, REC_VAMP, REC_VPIEZO, REC_CURRENT, REC_VS, REC_VS_MEAS, REC_QCORE, REC_QDEL,
 REC_X, REC_XSENSOR, REC_AUX, REC_VSENSE) = range(13)
N_REC_BASE = 13
REC_NAMES = ("reference", "dac", "v_amp", "v_piezo", "current", "vs", "vs_meas", "q_core",
             "q_delivered", "x", "x_sensor", "drive_aux", "v_sense_element")
REC_UNITS = ("", "V", "V", "V", "A", "V", "V", "C", "C", "m", "m", "", "V")
