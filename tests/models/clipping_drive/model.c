/*
 * A linear servo K exp(-s tau) / (s (T s + 1)) behind a drive that clips and slews (tests
 * only): the command is clipped to +-clip (which may lie inside the declared +-10 V of the
 * input, as a drive whose supply is lower than its command range does) and the applied
 * voltage moves by at most slew V/s (0: no rate limit). Between the drive and the sensor
 * the plant is linear_servo's, integrated exactly for the applied voltage held over a
 * tick; the applied voltage is an output (u_applied). Co-simulation only.
 */
#define MODEL_NAME "clipping_drive"
#define MODEL_DESCRIPTION "Linear servo behind a drive that clips at +-clip and slews at slew V/s"
#define MODEL_STOP_TIME 2.0

#define MODEL_VARIABLES(X)                                                                     \
    X(time, REAL, INDEPENDENT, CONTINUOUS, "s", 0.0, NAN, NAN, "Simulation time")              \
    X(command, REAL, INPUT, CONTINUOUS, "V", 0.0, -10.0, 10.0, "Drive command")               \
    X(load, REAL, INPUT, CONTINUOUS, "V", 0.0, NAN, NAN, "Input-referred disturbance")        \
    X(position, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Measured output")             \
    X(position_true, REAL, OUTPUT, CONTINUOUS, "m", 0.0, NAN, NAN, "Output without the sensor") \
    X(u_applied, REAL, OUTPUT, CONTINUOUS, "V", 0.0, NAN, NAN, "Voltage the drive applies")  \
    X(gain, REAL, PARAMETER, FIXED, "m/(V.s)", 0.07, -1e3, 1e3, "Velocity gain K")             \
    X(lag, REAL, PARAMETER, FIXED, "s", 0.016, 1e-6, 1e3, "Time constant T")                  \
    X(dead_time, REAL, PARAMETER, FIXED, "s", 0.012, 0.0, 1.0, "Dead time tau")               \
    X(clip, REAL, PARAMETER, FIXED, "V", 10.0, 1e-6, 1e6, "The drive clips its command here")  \
    X(slew, REAL, PARAMETER, FIXED, "V/s", 0.0, 0.0, 1e9, "Slew-rate limit (0: none)")        \
    SENSOR_NOISE_PARAMETERS(X, "m", 1.0)                                                    \
    X(p0, REAL, PARAMETER, FIXED, "m", 0.0, -1e3, 1e3, "Initial position")                    \
    X(rate, REAL, LOCAL, CONTINUOUS, "m/s", 0.0, NAN, NAN, "Velocity")


#include "sensor_model.h"
#include "servo_lag.h"

PILEAD_DEFINE_MODEL

typedef struct {
    Sensor sensor;
} State;

Status model_initialize(Instance *inst) {
    V(position_true) = V(p0);
    V(rate) = 0.0;
    V(u_applied) = 0.0;
    return sensor_model_new(inst, sizeof(State), V(position_true), VR_position) ? ST_OK : ST_FATAL;
}

static double advance(Instance *inst, double u, double h) {
    return servo_lag_advance(&V(position_true), &V(rate), V(gain), V(lag), u, h);
}

/* The drive: clipped to +-clip, then moved towards it by at most slew h. */
static double drive(Instance *inst, double h) {
    double u = V(command) + V(load);
    double c = V(clip);
    u = u > c ? c : u < -c ? -c : u;
    if (V(slew) > 0.0) {
        double d = u - V(u_applied), m = V(slew) * h;
        u = V(u_applied) + (d > m ? m : d < -m ? -m : d);
    }
    return u;
}

Status model_do_step(Instance *inst, double t, double h) {
    double u = drive(inst, h);
    V(u_applied) = u;
    return sensor_model_step(inst, t, h, u, advance, VR_position);
}

void model_free(Instance *inst) { sensor_model_free(inst); }
