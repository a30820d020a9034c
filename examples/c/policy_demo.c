/* Example 5: call the generated controller from a small C program.
 *
 * Reads one measurement per line from stdin, 8 + 6 + 10 + 2 + 1 numbers
 * (meas, ref, W, eta, t; see generated/README.md), calls wmr_controller_step and prints the
 * torque tau (2 numbers) and the error state x (4 numbers) per line.
 * Build: cc -std=c99 -pedantic -Wall -Wextra -Werror -I generated examples/c/policy_demo.c \
 *           generated/wmr.c -lm -o policy_demo
 */
#include <stdio.h>

#include "wmr.h"

#define MAX1(n) ((n) > 0 ? (n) : 1)
#define N_IN 27

int main(void) {
    const casadi_real* arg[MAX1(wmr_controller_step_SZ_ARG)];
    casadi_real* res[MAX1(wmr_controller_step_SZ_RES)];
    casadi_int iw[MAX1(wmr_controller_step_SZ_IW)];
    casadi_real w[MAX1(wmr_controller_step_SZ_W)];
    casadi_real in[N_IN], tau[2], x[4];
    int i, mem, n_lines = 0;

    wmr_controller_step_incref();
    mem = wmr_controller_step_checkout();
    for (;;) {
        for (i = 0; i < N_IN; ++i) {
            if (scanf("%lf", &in[i]) != 1) break;
        }
        if (i == 0) break;                        /* end of input */
        if (i != N_IN) {
            fprintf(stderr, "line %d: expected %d numbers, found %d\n", n_lines + 1, N_IN, i);
            return 2;
        }
        arg[0] = in;          /* meas[8] */
        arg[1] = in + 8;      /* ref[6]  */
        arg[2] = in + 14;     /* W[10]   */
        arg[3] = in + 24;     /* eta[2]  */
        arg[4] = in + 26;     /* t       */
        res[0] = tau; res[1] = 0; res[2] = 0; res[3] = 0; res[4] = 0; res[5] = x;
        if (wmr_controller_step(arg, res, iw, w, mem)) {
            fprintf(stderr, "line %d: wmr_controller_step failed\n", n_lines + 1);
            return 1;
        }
        printf("%.17g %.17g %.17g %.17g %.17g %.17g\n", tau[0], tau[1], x[0], x[1], x[2], x[3]);
        ++n_lines;
    }
    wmr_controller_step_release(mem);
    wmr_controller_step_decref();
    return 0;
}
