/* Calling the NMPC's exported solver from C, without Python or CasADi.
 *
 * NMPCController.export_c(DIR) writes DIR/nmpc_solver.c, DIR/nmpc_solver.h and DIR/layout.txt
 * (the layouts of the decision vector x and the parameter vector p). Build this driver with
 * the solver:
 *
 *     cc -O2 -I DIR examples/nmpc_embed.c DIR/nmpc_solver.c -lm -o nmpc_embed
 *
 * and run it on a file of solver inputs and the stage stride of layout.txt:
 *
 *     ./nmpc_embed INPUTS OUTPUT STAGE_STRIDE
 *
 * INPUTS holds, as little-endian float64 one after the other, the dense inputs x0, p, lbx, ubx,
 * lbg, ubg of nmpc_solver (their sizes are the solver's own, nmpc_solver_sparsity_in). In
 * rover software these vectors are filled every control period: x0 is the last solution
 * shifted by one stage (the warm start), p carries the state, slips, path preview, weights
 * and terminal cost as layout.txt lays it out, and the bounds are constant. OUTPUT receives
 * the first command, 4 steering angles [rad] then 4 wheel rates [rad/s], read from the solution
 * at the offsets layout.txt gives (steering = x[stride + 3 ...], wheel rates = x[NX + 4 ...]).
 */
#include <stdio.h>
#include <stdlib.h>

#include "nmpc_solver.h"

enum { NX = 15 };

/* Number of entries of input or output i (dense column vectors). */
static casadi_int dense_size(const casadi_int *sp) { return sp[0] * sp[1]; }

int main(int argc, char **argv) {
  if (argc != 4) {
    fprintf(stderr, "usage: %s INPUTS OUTPUT STAGE_STRIDE\n", argv[0]);
    return 2;
  }
  long stride = atol(argv[3]);
  casadi_int n_in = nmpc_solver_n_in(), n_out = nmpc_solver_n_out();
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  nmpc_solver_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real **arg = calloc((size_t)sz_arg, sizeof *arg);
  casadi_real **res = calloc((size_t)sz_res, sizeof *res);
  casadi_int *iw = calloc((size_t)sz_iw, sizeof *iw);
  casadi_real *w = calloc((size_t)sz_w, sizeof *w);
  casadi_real *in[16] = {0}, *out[16] = {0};

  FILE *f = fopen(argv[1], "rb");
  if (!f) { perror(argv[1]); return 1; }
  /* Inputs in the order of nlpsol: x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0. The file has the
   * first six; the multipliers' initial guesses stay zero. */
  for (casadi_int i = 0; i < n_in && i < 16; ++i) {
    casadi_int n = dense_size(nmpc_solver_sparsity_in(i));
    in[i] = calloc((size_t)n, sizeof(casadi_real));
    if (i < 6 && fread(in[i], sizeof(casadi_real), (size_t)n, f) != (size_t)n) {
      fprintf(stderr, "%s: too short for input %s (%ld values)\n", argv[1],
              nmpc_solver_name_in(i), (long)n);
      return 1;
    }
    arg[i] = in[i];
  }
  fclose(f);
  for (casadi_int i = 0; i < n_out && i < 16; ++i) {
    out[i] = calloc((size_t)dense_size(nmpc_solver_sparsity_out(i)), sizeof(casadi_real));
    res[i] = out[i];
  }

  int mem = nmpc_solver_checkout();
  int status = nmpc_solver(arg, res, iw, w, mem);
  nmpc_solver_release(mem);

  /* Output 0 is the solution x: the first stage's steering states and wheel-rate inputs. */
  const casadi_real *x = out[0];
  double command[8];
  for (int k = 0; k < 4; ++k) {
    command[k] = x[stride + 3 + k];
    command[4 + k] = x[NX + 4 + k];
  }
  FILE *g = fopen(argv[2], "wb");
  if (!g) { perror(argv[2]); return 1; }
  fwrite(command, sizeof(double), 8, g);
  fclose(g);
  printf("status %d, steering %.4f %.4f %.4f %.4f rad, wheel rates %.4f %.4f %.4f %.4f rad/s\n",
         status, command[0], command[1], command[2], command[3], command[4], command[5],
         command[6], command[7]);
  return 0;
}
