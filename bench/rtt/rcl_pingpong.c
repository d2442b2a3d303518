/* Two-process ping-pong of ncs_interfaces/msg/Sample straight on rcl (no rclpy, no rclcpp).
 *
 *   rcl_pingpong pong N [depth]   # echoes /rtt/ping -> /rtt/pong for 200 warm-up + N messages, then exits
 *   rcl_pingpong ping N [depth]   # 200 warm-up + N round trips
 * Both print "CPU <ms of process CPU (all threads) per message over the N measured ones>";
 * ping also prints "RTT <mean ms> <median ms> <p90 ms>" over the N measured round trips.
 *
 * QoS: reliable, volatile, keep-last `depth` (default 10), both sides.
 * Each side: one rcl_wait_set with one subscription; rcl_wait (blocking), rcl_take, rcl_publish.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <rcl/rcl.h>
#include <rcl/error_handling.h>
#include <rosidl_runtime_c/message_type_support_struct.h>
#include <ncs_interfaces/msg/sample.h>

#define CK(x) do { rcl_ret_t r_ = (x); if (r_ != RCL_RET_OK) { \
  fprintf(stderr, "%s:%d %s -> %d: %s\n", __FILE__, __LINE__, #x, (int)r_, rcl_get_error_string().str); \
  exit(1); } } while (0)

static double now_s(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + t.tv_nsec * 1e-9;
}
static double cpu_s(void) {
  struct timespec t; clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t); return t.tv_sec + t.tv_nsec * 1e-9;
}
static int cmpd(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y);
}

int main(int argc, char **argv) {
  if (argc < 2) { fprintf(stderr, "usage: %s ping N [depth] | pong [depth]\n", argv[0]); return 2; }
  int ping = strcmp(argv[1], "ping") == 0;
  long n = argc > 2 ? atol(argv[2]) : 5000;
  int depth = argc > 3 ? atoi(argv[3]) : 10;
  rcl_allocator_t alloc = rcl_get_default_allocator();

  rcl_init_options_t io = rcl_get_zero_initialized_init_options();
  CK(rcl_init_options_init(&io, alloc));
  rcl_context_t ctx = rcl_get_zero_initialized_context();
  CK(rcl_init(0, NULL, &io, &ctx));

  rcl_node_t node = rcl_get_zero_initialized_node();
  rcl_node_options_t no = rcl_node_get_default_options();
  CK(rcl_node_init(&node, ping ? "c_ping" : "c_pong", "", &ctx, &no));

  const rosidl_message_type_support_t *ts = ROSIDL_GET_MSG_TYPE_SUPPORT(ncs_interfaces, msg, Sample);
  rmw_qos_profile_t q = rmw_qos_profile_default;
  q.reliability = RMW_QOS_POLICY_RELIABILITY_RELIABLE;
  q.durability = RMW_QOS_POLICY_DURABILITY_VOLATILE;
  q.history = RMW_QOS_POLICY_HISTORY_KEEP_LAST;
  q.depth = depth;

  rcl_publisher_t pub = rcl_get_zero_initialized_publisher();
  rcl_publisher_options_t po = rcl_publisher_get_default_options();
  po.qos = q;
  CK(rcl_publisher_init(&pub, &node, ts, ping ? "/rtt/ping" : "/rtt/pong", &po));

  rcl_subscription_t sub = rcl_get_zero_initialized_subscription();
  rcl_subscription_options_t so = rcl_subscription_get_default_options();
  so.qos = q;
  CK(rcl_subscription_init(&sub, &node, ts, ping ? "/rtt/pong" : "/rtt/ping", &so));

  rcl_wait_set_t ws = rcl_get_zero_initialized_wait_set();
  CK(rcl_wait_set_init(&ws, 1, 0, 0, 0, 0, 0, &ctx, alloc));

  ncs_interfaces__msg__Sample msg;
  ncs_interfaces__msg__Sample__init(&msg);

  if (ping) {  /* wait for matching both ways */
    for (;;) {
      size_t a = 0, b = 0;
      CK(rcl_publisher_get_subscription_count(&pub, &a));
      CK(rcl_subscription_get_publisher_count(&sub, &b));
      if (a >= 1 && b >= 1) break;
      struct timespec d = {0, 20000000}; nanosleep(&d, NULL);
    }
    struct timespec d = {1, 0}; nanosleep(&d, NULL);
  }

  long warm = 200, total = warm + n;
  double c0 = 0;
  double *rt = ping ? malloc(sizeof(double) * n) : NULL;
  double t0 = 0, tstart = 0;
  if (ping) { t0 = now_s(); msg.value = 0; CK(rcl_publish(&pub, &msg, NULL)); }
  for (long i = 0; i < total;) {
    CK(rcl_wait_set_clear(&ws));
    CK(rcl_wait_set_add_subscription(&ws, &sub, NULL));
    rcl_ret_t r = rcl_wait(&ws, RCL_S_TO_NS(5));
    if (r == RCL_RET_TIMEOUT) { if (ping || i > 0) { fprintf(stderr, "timeout at %ld\n", i); return 1; } continue; }
    CK(r);
    rmw_message_info_t info;
    r = rcl_take(&sub, &msg, &info, NULL);
    if (r == RCL_RET_SUBSCRIPTION_TAKE_FAILED) continue;
    CK(r);
    if (i == warm) c0 = cpu_s();
    if (ping) {
      double t1 = now_s();
      if (i >= warm) rt[i - warm] = t1 - t0;
      i++;
      if (i == warm) tstart = t1;
      if (i == total) { double tend = t1;
        double mean = (tend - tstart) / n * 1e3;
        qsort(rt, n, sizeof(double), cmpd);
        printf("RTT %.5f %.5f %.5f\n", mean, rt[n / 2] * 1e3, rt[(long)(n * 0.9)] * 1e3);
        printf("CPU %.5f\n", (cpu_s() - c0) / n * 1e3);
        fflush(stdout);
        break; }
      t0 = t1;
      msg.value += 1;
    }
    CK(rcl_publish(&pub, &msg, NULL));
    if (!ping) { i++; if (i == total) { printf("CPU %.5f\n", (cpu_s() - c0) / n * 1e3); fflush(stdout); } }
  }
  if (!ping) {  /* linger until ping has gone, so the last reply is surely delivered (max 10 s) */
    for (int k = 0; k < 500; k++) {
      size_t a = 0;
      CK(rcl_publisher_get_subscription_count(&pub, &a));
      if (a == 0) break;
      struct timespec d = {0, 20000000}; nanosleep(&d, NULL);
    }
  }
  ncs_interfaces__msg__Sample__fini(&msg);
  rcl_wait_set_fini(&ws);
  rcl_subscription_fini(&sub, &node);
  rcl_publisher_fini(&pub, &node);
  rcl_node_fini(&node);
  rcl_shutdown(&ctx);
  rcl_context_fini(&ctx);
  return 0;
}
