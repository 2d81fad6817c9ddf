/*
 * cdm_sil: software-in-the-loop harness for the CDMSense rig firmware.
 *
 * Runs the firmware's .elf on simavr's ATmega2560 at 16 MHz, in real time (or at --speed times
 * real time, or as fast as it goes with --speed 0). UART0 is bridged to a pseudo-terminal that a
 * host opens exactly as it would open the board's USB serial port. The rig's pins are coupled to
 * a physics model through a line-based control channel on stdin/stdout:
 *
 * stdout (harness -> model), one event per line, <cyc> the simulated CPU cycle:
 *   PTY <path>                         the pseudo-terminal of UART0 (first line)
 *   READY <f_cpu>                      the firmware runs
 *   P <cyc> <A|B|L|R> <+1|-1>          a step pulse (rising STEP edge) and its direction
 *   U <cyc> <line>                     a complete line the firmware sent, <cyc> at its '$'
 *   E <cyc> <L|R> <count>              an encoder reached the count it was sent to
 *   T <cyc>                            answer to `time`, and every --tick-us of simulated time
 *   M <addr> <hex bytes>               answer to `peek`
 *   X <cyc> <reason>                   the simulation stopped (firmware crashed or `quit`)
 * stdin (model -> harness); end of file on a pipe ends the simulation (the model went away),
 * on /dev/null or a file it only ends the control channel:
 *   adc <channel> <millivolts>         the voltage on ADC0..15 (A0 = left RFS, A1 = right RFS)
 *   enc <L|R> <count>                  move an encoder to an absolute count; the harness turns it
 *                                      into quadrature edges at most --edge-hz edges per second
 *   pin <port><bit> <0|1>              drive an input pin, e.g. `pin D7 1` opens the e-stop
 *   time | peek <addr> <len> | reset | tap <0|1> | quit
 *   reset <ext|power|brownout|watchdog>   a reset with that cause's MCUSR flag set (a bare
 *                                      `reset` sets none, as simavr's avr_reset); `power` and
 *                                      `brownout` also lose the SRAM (filled with a pattern)
 *   sync                               with --lockstep: the model has taken the last step pulse
 *                                      in and updated the inputs; the simulation goes on
 *
 * The Adafruit Motor Shield v2 build is served by a model of the shield's PCA9685 on I2C (0x60):
 * the coil states it is told to drive are decoded back into full steps of stepper port 1 (M1/M2,
 * actuator A) and port 2 (M3/M4, actuator B), and reported as `P` lines like STEP/DIR pulses.
 *
 * With --lockstep the simulation pauses after every step pulse until the model answers `sync`, so
 * that what the model does with a step (an encoder moving with the rack it drives) reaches the
 * firmware's pins as promptly as it would on the bench, however slow the model is.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <inttypes.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_twi.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"
#include "sim_cycle_timers.h"

#include "sil_pins.h"

#define F_CPU_HZ 16000000UL
#define BUF_SIZE 65536

static avr_t *avr;
static int pty_master = -1, pty_slave = -1;
static char pty_path[128];
static const char *link_path;

/* UART <-> pty */
static uint8_t to_pty[BUF_SIZE];
static size_t to_pty_len;
static uint8_t from_pty[BUF_SIZE];
static size_t from_pty_len, from_pty_done;
static int uart_xon = 1;
static int host_present, reset_on_open;
static uint64_t hold_until_ns; /* in reset after a host opened the port: the bootloader's time */
#define BOOTLOADER_HOLD_NS 100000000ULL
static uint64_t now_ns(void);
static avr_irq_t *uart_in_irq;
static uint64_t pty_dropped;

/* Line tap */
static int tap_on = 1;
static char tap_line[512];
static size_t tap_len;
static avr_cycle_count_t tap_cycle;

/* Steps */
static int dir_state[4];
static int step_state[4];

/* Encoders */
typedef struct {
	long count;  /* count the quadrature lines currently represent */
	long target; /* count the model asked for */
	int reported;
	sil_pin_t pin_a, pin_b;
} encoder_t;
static encoder_t enc[2];
static avr_cycle_count_t edge_cycles;
static avr_cycle_count_t tick_cycles;

static uint32_t adc_mv[16];
static int adc_set[16];

static char ctl_buf[4096];
static size_t ctl_len;
static volatile sig_atomic_t stop_requested;
static int lockstep, no_shield;
static int stdin_is_pipe, stdin_open = 1;
static int awaiting_sync;

static void out(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
static void out(const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vfprintf(stdout, fmt, ap);
	va_end(ap);
	fputc('\n', stdout);
}

static void die(const char *fmt, ...) __attribute__((format(printf, 1, 2), noreturn));
static void die(const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	fputs("cdm_sil: ", stderr);
	vfprintf(stderr, fmt, ap);
	va_end(ap);
	fputc('\n', stderr);
	exit(2);
}

/* Inputs the harness drives. simavr 1.6 models a pull-up by raising the pin to 1 when the firmware
 * writes PORTx with the pin an input (pinMode INPUT_PULLUP), which would overwrite what the
 * harness drives; so every driven pin is watched, and re-asserted one cycle after anything else
 * moved it. (simavr's "external pull" ioctl does the same job but makes every PIN read slow.) */
#define MAX_DRIVEN 8
static struct {
	sil_pin_t pin;
	avr_irq_t *irq;
	int level;
} driven[MAX_DRIVEN];
static int n_driven;

static avr_irq_t *pin_irq(sil_pin_t p);

static avr_cycle_count_t reassert(struct avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a;
	(void)when;
	intptr_t i = (intptr_t)param;
	if ((int)driven[i].irq->value != driven[i].level)
		avr_raise_irq(driven[i].irq, (uint32_t)driven[i].level);
	return 0;
}

static void driven_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	intptr_t i = (intptr_t)param;
	if ((int)(value != 0) != driven[i].level)
		avr_cycle_timer_register(avr, 1, reassert, param);
}

static void drive_pin(sil_pin_t p, int level)
{
	int i;
	for (i = 0; i < n_driven; i++)
		if (driven[i].pin.port == p.port && driven[i].pin.bit == p.bit)
			break;
	if (i == n_driven) {
		if (n_driven == MAX_DRIVEN)
			die("too many driven pins");
		driven[i].pin = p;
		driven[i].irq = pin_irq(p);
		driven[i].level = -1;
		n_driven++;
		avr_irq_register_notify(driven[i].irq, driven_hook, (void *)(intptr_t)i);
	}
	const int fresh = driven[i].level < 0;
	driven[i].level = level ? 1 : 0;
	/* A raise to the value the IRQ holds notifies nobody, and after a reset the PIN register
	 * need not hold it (avr_reset() clears PIN, not the IRQ values): a pin first driven high
	 * after the reset on open, where the pull-up had already raised its IRQ, would read low.
	 * Going through the other level first makes the raise a change; no cycle runs between. */
	if (fresh && (int)driven[i].irq->value == driven[i].level)
		avr_raise_irq(driven[i].irq, (uint32_t)!driven[i].level);
	avr_raise_irq(driven[i].irq, (uint32_t)driven[i].level);
}

static avr_irq_t *pin_irq(sil_pin_t p)
{
	avr_irq_t *irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(p.port), p.bit);
	if (!irq)
		die("no IRQ for pin %c%d", p.port, p.bit);
	return irq;
}

/* --- UART ----------------------------------------------------------------------------------- */

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	uint8_t c = (uint8_t)value;
	if (to_pty_len < BUF_SIZE)
		to_pty[to_pty_len++] = c;
	else
		pty_dropped++;
	if (!tap_on)
		return;
	if (c == '$') {
		tap_len = 0;
		tap_cycle = avr->cycle;
	}
	if (c == '\n') {
		tap_line[tap_len] = '\0';
		if (tap_len > 0)
			out("U %" PRIu64 " %s", (uint64_t)tap_cycle, tap_line);
		tap_len = 0;
	} else if (c != '\r' && tap_len < sizeof(tap_line) - 1) {
		tap_line[tap_len++] = (char)c;
	}
}

static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq; (void)value; (void)param;
	uart_xon = 1;
}

static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq; (void)value; (void)param;
	uart_xon = 0;
}

static void pty_open(void)
{
	pty_master = posix_openpt(O_RDWR | O_NOCTTY);
	if (pty_master < 0 || grantpt(pty_master) < 0 || unlockpt(pty_master) < 0)
		die("cannot create a pseudo-terminal: %s", strerror(errno));
	const char *name = ptsname(pty_master);
	if (!name)
		die("ptsname: %s", strerror(errno));
	snprintf(pty_path, sizeof(pty_path), "%s", name);
	/* Make the line raw once (a pty keeps its termios while the master is open): in the default
	 * cooked mode the line discipline would echo the firmware's output back into the firmware
	 * until a host sets its own termios. Then close it again, so that POLLHUP on the master says
	 * whether a host has the port open. */
	pty_slave = open(pty_path, O_RDWR | O_NOCTTY);
	if (pty_slave < 0)
		die("cannot open %s: %s", pty_path, strerror(errno));
	struct termios t;
	tcgetattr(pty_slave, &t);
	cfmakeraw(&t);
	cfsetispeed(&t, B115200);
	cfsetospeed(&t, B115200);
	tcsetattr(pty_slave, TCSANOW, &t);
	close(pty_slave);
	pty_slave = -1;
	fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
	if (link_path) {
		unlink(link_path);
		if (symlink(pty_path, link_path) < 0)
			die("cannot link %s to %s: %s", link_path, pty_path, strerror(errno));
	}
}

static void reset_board(void);

static void pty_service(void)
{
	/* Like a board's USB serial bridge, send nothing while no host has the port open, so that a
	 * host never starts with stale lines; with --reset-on-open, opening the port resets the
	 * MCU as DTR does on a real Mega. */
	struct pollfd pfd = {.fd = pty_master, .events = POLLIN};
	int present = poll(&pfd, 1, 0) >= 0 && !(pfd.revents & POLLHUP);
	if (present && !host_present && reset_on_open) {
		/* DTR pulls RESET low; the bootloader then listens for ~100 ms before it starts the
		 * sketch. The MCU is held meanwhile, and what the host sends is lost, as on a Mega. */
		reset_board();
		to_pty_len = 0; /* what the old run said since the last service never left the board */
		tap_len = 0;
		hold_until_ns = now_ns() + BOOTLOADER_HOLD_NS;
	}
	host_present = present;
	if (!present) {
		to_pty_len = 0;
		return;
	}
	if (hold_until_ns) {
		uint8_t junk[256];
		while (read(pty_master, junk, sizeof(junk)) > 0)
			;
		return;
	}
	if (to_pty_len > 0) {
		ssize_t n = write(pty_master, to_pty, to_pty_len);
		if (n > 0) {
			memmove(to_pty, to_pty + n, to_pty_len - (size_t)n);
			to_pty_len -= (size_t)n;
		} else if (n < 0 && errno != EAGAIN && errno != EINTR) {
			to_pty_len = 0; /* nobody listening: a real USB-serial bridge drops too */
		}
	}
	if (from_pty_done == from_pty_len) {
		from_pty_done = from_pty_len = 0;
		ssize_t n = read(pty_master, from_pty, sizeof(from_pty));
		if (n > 0)
			from_pty_len = (size_t)n;
	}
	while (uart_xon && from_pty_done < from_pty_len)
		avr_raise_irq(uart_in_irq, from_pty[from_pty_done++]);
}

/* --- Adafruit Motor Shield v2: a PCA9685 on I2C ----------------------------------------------- */

#define PCA9685_ADDR 0x60
static struct {
	uint8_t reg[256];
	uint8_t pointer;
	int selected;   /* addressed for writing in the current transaction */
	int have_pointer;
	int phase[2];   /* last valid full-step phase of each stepper port, -1 before the first */
	int absent;     /* --no-shield: nobody answers at 0x60 */
	avr_irq_t *twi_in;
} pca;

/* PCA9685 channels {PWMA, AIN2, AIN1, PWMB, BIN2, BIN1} of the shield's two stepper ports. */
static const int PCA_PORT_PINS[2][6] = {{8, 9, 10, 13, 12, 11}, {2, 3, 4, 7, 6, 5}};

static int pca_pin(int channel)
{
	const uint8_t *led = &pca.reg[6 + 4 * channel]; /* ON_L, ON_H, OFF_L, OFF_H */
	if (led[3] & 0x10)
		return 0; /* full off wins */
	if (led[1] & 0x10)
		return 1;
	return (led[2] | (led[3] & 0x0F) << 8) > (led[0] | (led[1] & 0x0F) << 8); /* some PWM */
}

static void pca_decode_steps(void)
{
	for (int port = 0; port < 2; port++) {
		const int *p = PCA_PORT_PINS[port];
		if (!pca_pin(p[0]) || !pca_pin(p[3]))
			continue; /* bridges not driven */
		int a = pca_pin(p[2]) - pca_pin(p[1]);
		int b = pca_pin(p[5]) - pca_pin(p[4]);
		if (!a || !b)
			continue; /* between the two writes of a step */
		int phase = a > 0 ? (b > 0 ? 0 : 3) : (b > 0 ? 1 : 2);
		int last = pca.phase[port];
		pca.phase[port] = phase;
		if (last < 0 || phase == last)
			continue;
		int d = ((phase - last) & 3) == 1 ? +1 : ((phase - last) & 3) == 3 ? -1 : 0;
		if (!d) {
			fprintf(stderr, "cdm_sil: motor shield port %d skipped a phase\n", port + 1);
			continue;
		}
		out("P %" PRIu64 " %c %s", (uint64_t)avr->cycle, port ? 'B' : 'A', d > 0 ? "+1" : "-1");
		if (lockstep)
			awaiting_sync++;
	}
}

static void twi_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	avr_twi_msg_irq_t v;
	v.u.v = value;
	if (v.u.twi.msg & TWI_COND_STOP) {
		if (pca.selected)
			pca_decode_steps();
		pca.selected = 0;
	}
	if (v.u.twi.msg & TWI_COND_START) {
		pca.selected = 0;
		pca.have_pointer = 0;
		if (!pca.absent && v.u.twi.addr == (PCA9685_ADDR << 1)) { /* writes only */
			pca.selected = 1;
			avr_raise_irq(pca.twi_in, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
		}
	}
	if (pca.selected && (v.u.twi.msg & TWI_COND_WRITE)) {
		avr_raise_irq(pca.twi_in, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
		if (!pca.have_pointer) {
			pca.pointer = v.u.twi.data;
			pca.have_pointer = 1;
		} else {
			pca.reg[pca.pointer] = v.u.twi.data;
			if (pca.reg[0] & 0x20) /* MODE1.AI: auto-increment */
				pca.pointer++;
		}
	}
}

/* The shield keeps its registers through a reset of the Mega, and the firmware initialises it
 * again at boot: starting the phase tracking afresh is all a reset needs. */
static void pca_power_on(void)
{
	pca.selected = 0;
	pca.have_pointer = 0;
	pca.phase[0] = pca.phase[1] = -1;
}

static void pca_init(void)
{
	memset(&pca, 0, sizeof(pca));
	pca.reg[0] = 0x11; /* MODE1 after power-up: SLEEP | ALLCALL */
	for (int ch = 0; ch < 16; ch++)
		pca.reg[6 + 4 * ch + 3] = 0x10; /* all outputs full off */
	pca_power_on();
	pca.absent = no_shield;
	pca.twi_in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
	avr_irq_t *twi_out = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT);
	if (!pca.twi_in || !twi_out)
		die("simavr's atmega2560 has no TWI");
	avr_irq_register_notify(twi_out, twi_hook, NULL);
}

/* --- pins ------------------------------------------------------------------------------------ */

static void dir_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	dir_state[(intptr_t)param] = value ? 1 : 0;
}

static void step_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	int ch = (int)(intptr_t)param;
	int level = value ? 1 : 0;
	if (level && !step_state[ch]) {
		out("P %" PRIu64 " %c %s", (uint64_t)avr->cycle, SIL_STEP_NAME[ch],
		    dir_state[ch] ? "+1" : "-1");
		if (lockstep)
			awaiting_sync++;
	}
	step_state[ch] = level;
}

/* Gray sequence of (A, B) for increasing counts: 00 -> 10 -> 11 -> 01, as the firmware decodes. */
static void encoder_drive(encoder_t *e)
{
	static const int a_of[4] = {0, 1, 1, 0}, b_of[4] = {0, 0, 1, 1};
	int phase = (int)(((e->count % 4) + 4) % 4);
	drive_pin(e->pin_a, a_of[phase]);
	drive_pin(e->pin_b, b_of[phase]);
}

static avr_cycle_count_t encoder_tick(struct avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a;
	(void)param;
	for (int i = 0; i < 2; i++) {
		encoder_t *e = &enc[i];
		if (e->count == e->target) {
			if (!e->reported) {
				out("E %" PRIu64 " %c %ld", (uint64_t)when, i ? 'R' : 'L', e->count);
				e->reported = 1;
			}
			continue;
		}
		e->count += e->target > e->count ? 1 : -1;
		encoder_drive(e); /* one edge: exactly one of A, B changes */
	}
	return when + edge_cycles;
}

static avr_cycle_count_t tick(struct avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a;
	(void)param;
	out("T %" PRIu64, (uint64_t)when);
	return when + tick_cycles;
}

static void apply_inputs(void)
{
	for (int ch = 0; ch < 16; ch++)
		if (adc_set[ch])
			avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + ch),
				      adc_mv[ch]);
	for (int i = 0; i < 2; i++)
		encoder_drive(&enc[i]);
}

/* simavr polls a low INTn pin every cycle for level triggering, even when the firmware set the
 * pin for edges (CHANGE): a 10x slowdown with an encoder line resting low. avr_reset() restores
 * the strict default, so this is done after every reset too. */
static void relax_level_triggers(void)
{
	for (int i = 0; i < 8; i++)
		avr_extint_set_strict_lvl_trig(avr, (uint8_t)i, 0);
}

static void start_timers(void)
{
	avr_cycle_timer_register(avr, edge_cycles, encoder_tick, NULL);
	if (tick_cycles)
		avr_cycle_timer_register(avr, tick_cycles, tick, NULL);
}

static void pca_power_on(void);

/* The reset button: the MCU restarts, the outside world (inputs, shield) stays as it is. */
static void reset_board(void)
{
	avr_reset(avr); /* also clears every cycle timer */
	relax_level_triggers();
	start_timers();
	pca_power_on();
	/* avr_reset() clears the PIN registers but not the pins' IRQ values, and raising an IRQ to
	 * the value it holds notifies nobody: a pin driven high would read low after a reset. Going
	 * through the other level first makes the raise a change. */
	for (int i = 0; i < n_driven; i++) {
		avr_raise_irq(driven[i].irq, (uint32_t)!driven[i].level);
		avr_raise_irq(driven[i].irq, (uint32_t)driven[i].level);
	}
	for (int ch = 0; ch < 16; ch++)
		if (adc_set[ch])
			avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + ch),
				      adc_mv[ch]);
}

/* The cause of a reset, as the MCU's status register MCUSR tells it to the firmware: avr_reset()
 * clears the I/O space, MCUSR with it, so the flag is set afterwards, before the first
 * instruction runs. A power-on or brown-out also loses the SRAM: it comes up as noise, here a
 * fixed pseudo-random pattern (the firmware's .noinit copy of the positions must not survive). */
#define MCUSR_DATA_ADDR 0x54 /* MCUSR: I/O 0x34 on the ATmega2560 */
static int reset_with_cause(const char *cause)
{
	int bit;
	if (!strcmp(cause, "power"))
		bit = 0; /* PORF */
	else if (!strcmp(cause, "ext"))
		bit = 1; /* EXTRF */
	else if (!strcmp(cause, "brownout"))
		bit = 2; /* BORF */
	else if (!strcmp(cause, "watchdog"))
		bit = 3; /* WDRF */
	else
		return 0;
	if (bit == 0 || bit == 2) {
		uint32_t x = 0x9E3779B9u;
		for (uint32_t a = avr->ioend + 1u; a <= avr->ramend; a++) {
			x ^= x << 13;
			x ^= x >> 17;
			x ^= x << 5;
			avr->data[a] = (uint8_t)x;
		}
	}
	avr->data[MCUSR_DATA_ADDR] |= (uint8_t)(1u << bit);
	return 1;
}

/* --- control channel -------------------------------------------------------------------------- */

static void control_line(char *line)
{
	char word[16] = "", arg1[32] = "";
	long v = 0;
	int n = sscanf(line, "%15s %31s %ld", word, arg1, &v);
	if (n <= 0)
		return;
	if (!strcmp(word, "adc") && n == 3) {
		int ch = atoi(arg1);
		if (ch < 0 || ch > 15 || v < 0 || v > 5000) {
			fprintf(stderr, "cdm_sil: bad adc command: %s\n", line);
			return;
		}
		adc_mv[ch] = (uint32_t)v;
		adc_set[ch] = 1;
		avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + ch), adc_mv[ch]);
	} else if (!strcmp(word, "enc") && n == 3 && (arg1[0] == 'L' || arg1[0] == 'R')) {
		encoder_t *e = &enc[arg1[0] == 'R'];
		e->target = v;
		e->reported = 0;
	} else if (!strcmp(word, "pin") && n == 3 && strlen(arg1) == 2) {
		sil_pin_t p = {arg1[0], arg1[1] - '0'};
		if (p.bit < 0 || p.bit > 7) {
			fprintf(stderr, "cdm_sil: bad pin command: %s\n", line);
			return;
		}
		drive_pin(p, v != 0);
	} else if (!strcmp(word, "time")) {
		out("T %" PRIu64, (uint64_t)avr->cycle);
	} else if (!strcmp(word, "peek") && n == 3) {
		unsigned long addr = strtoul(arg1, NULL, 0);
		if (addr >= 0x800000)
			addr -= 0x800000; /* avr-nm's data-space addresses */
		if (v < 1 || v > 64 || addr + (unsigned long)v > avr->ramend + 1UL) {
			fprintf(stderr, "cdm_sil: bad peek: %s\n", line);
			return;
		}
		char hex[3 * 64 + 1] = "";
		for (long i = 0; i < v; i++)
			sprintf(hex + 2 * i, "%02X", avr->data[addr + (unsigned long)i]);
		out("M %#lx %s", addr, hex);
	} else if (!strcmp(word, "tap") && n >= 2) {
		tap_on = atoi(arg1) != 0;
	} else if (!strcmp(word, "reset")) {
		reset_board();
		if (n >= 2 && !reset_with_cause(arg1))
			fprintf(stderr, "cdm_sil: bad reset cause: %s\n", line);
	} else if (!strcmp(word, "sync")) {
		if (awaiting_sync > 0)
			awaiting_sync--;
	} else if (!strcmp(word, "quit")) {
		stop_requested = 1;
	} else {
		fprintf(stderr, "cdm_sil: unknown control line: %s\n", line);
	}
}

static void control_service(void);

/* Blocks until the model has answered every step pulse with `sync` (or went away). */
static void wait_for_sync(void)
{
	fflush(stdout);
	while (awaiting_sync > 0 && !stop_requested) {
		struct pollfd pfd = {.fd = STDIN_FILENO, .events = POLLIN};
		if (poll(&pfd, 1, 1000) < 0 && errno != EINTR)
			die("poll: %s", strerror(errno));
		control_service();
	}
}

static void control_service(void)
{
	while (stdin_open) {
		ssize_t n = read(STDIN_FILENO, ctl_buf + ctl_len, sizeof(ctl_buf) - 1 - ctl_len);
		if (n == 0) {
			if (stdin_is_pipe)
				stop_requested = 1; /* the model went away */
			else
				stdin_open = 0; /* /dev/null or a file: run on without a model */
			return;
		}
		if (n < 0)
			return;
		ctl_len += (size_t)n;
		char *start = ctl_buf, *nl;
		while ((nl = memchr(start, '\n', ctl_len - (size_t)(start - ctl_buf)))) {
			*nl = '\0';
			control_line(start);
			start = nl + 1;
		}
		ctl_len -= (size_t)(start - ctl_buf);
		memmove(ctl_buf, start, ctl_len);
		if (ctl_len == sizeof(ctl_buf) - 1)
			ctl_len = 0; /* runaway line */
	}
}

/* --- main ------------------------------------------------------------------------------------ */

static uint64_t now_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (uint64_t)ts.tv_sec * 1000000000ULL + (uint64_t)ts.tv_nsec;
}

static void on_signal(int sig)
{
	(void)sig;
	stop_requested = 1;
}

static void quiet_logger(avr_t *a, const int level, const char *format, va_list ap)
{
	if (level <= (a ? a->log : LOG_ERROR))
		vfprintf(stderr, format, ap);
}

static void usage(void)
{
	fprintf(stderr, "usage: cdm_sil [--speed X] [--link PATH] [--edge-hz N] [--lockstep] [--reset-on-open]\n               [--no-tap] [--no-shield] [--tick-us N] FIRMWARE.elf\n"
			"  --speed X    simulated seconds per real second (default 1; 0: no throttle)\n"
			"  --link PATH  also make PATH a symlink to the pseudo-terminal\n"
			"  --edge-hz N  fastest quadrature edge rate generated (default 20000)\n"
			"  --no-shield  no motor shield on I2C (the PCA9685 at 0x60 does not answer)\n"
			"  --no-tap     do not copy the firmware's lines to stdout\n"
			"  --reset-on-open  reset the MCU when a host opens the pty (DTR on a Mega)\n"
			"  --lockstep   pause after each step pulse until the model answers `sync`\n"
			"  --tick-us N  report the simulated time every N us (default 5000; 0: never)\n");
	exit(2);
}

int main(int argc, char **argv)
{
	double speed = 1.0;
	long edge_hz = 20000;
	long tick_us = 5000;
	static const struct option opts[] = {{"speed", required_argument, 0, 's'},
					     {"link", required_argument, 0, 'l'},
					     {"edge-hz", required_argument, 0, 'e'},
					     {"tick-us", required_argument, 0, 't'},
					     {"lockstep", no_argument, 0, 'k'},
					     {"reset-on-open", no_argument, 0, 'r'},
					     {"no-tap", no_argument, 0, 'n'},
					     {"no-shield", no_argument, 0, 'S'},
					     {"help", no_argument, 0, 'h'},
					     {0, 0, 0, 0}};
	int c;
	while ((c = getopt_long(argc, argv, "s:l:e:t:krnSh", opts, NULL)) != -1) {
		switch (c) {
		case 's': speed = atof(optarg); break;
		case 'l': link_path = optarg; break;
		case 'e': edge_hz = atol(optarg); break;
		case 't': tick_us = atol(optarg); break;
		case 'k': lockstep = 1; break;
		case 'r': reset_on_open = 1; break;
		case 'n': tap_on = 0; break;
		case 'S': no_shield = 1; break;
		default: usage();
		}
	}
	if (optind != argc - 1 || speed < 0 || edge_hz < 1 || edge_hz > 200000 || tick_us < 0)
		usage();

	setvbuf(stdout, NULL, _IOFBF, 1 << 16);
	signal(SIGINT, on_signal);
	signal(SIGTERM, on_signal);
	signal(SIGPIPE, SIG_IGN);
	avr_global_logger_set(quiet_logger);

	elf_firmware_t fw;
	memset(&fw, 0, sizeof(fw));
	if (elf_read_firmware(argv[optind], &fw) != 0)
		die("cannot read firmware %s", argv[optind]);
	avr = avr_make_mcu_by_name("atmega2560");
	if (!avr)
		die("simavr has no atmega2560");
	avr_init(avr);
	avr->frequency = F_CPU_HZ;
	avr->vcc = avr->avcc = avr->aref = 5000;
	avr->log = LOG_ERROR;
	avr_load_firmware(avr, &fw);
	avr->frequency = F_CPU_HZ; /* the ELF carries no .mmcu section: set it after loading too */

	/* UART0: no console echo, no poll-sleeping (we throttle ourselves). */
	uint32_t flags = 0;
	avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
	flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
	avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
	uart_in_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
				uart_out_hook, NULL);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
				uart_xon_hook, NULL);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
				uart_xoff_hook, NULL);

	pca_init();
	for (intptr_t ch = 0; ch < 4; ch++) {
		avr_irq_register_notify(pin_irq(SIL_DIR[ch]), dir_hook, (void *)ch);
		avr_irq_register_notify(pin_irq(SIL_STEP[ch]), step_hook, (void *)ch);
	}
	for (int i = 0; i < 2; i++) {
		enc[i].pin_a = SIL_ENC_A[i];
		enc[i].pin_b = SIL_ENC_B[i];
		enc[i].reported = 1;
	}
	relax_level_triggers();
	apply_inputs();
	drive_pin(SIL_ESTOP, 0); /* e-stop contact closed */
	edge_cycles = F_CPU_HZ / (unsigned long)edge_hz;
	tick_cycles = (avr_cycle_count_t)tick_us * (F_CPU_HZ / 1000000UL);
	start_timers();

	pty_open();
	struct stat st;
	stdin_is_pipe = fstat(STDIN_FILENO, &st) == 0 && (S_ISFIFO(st.st_mode) || S_ISSOCK(st.st_mode));
	fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
	out("PTY %s", pty_path);
	out("READY %lu", F_CPU_HZ);
	fflush(stdout);

	const uint64_t t0 = now_ns();
	const avr_cycle_count_t c0 = avr->cycle;
	int state = cpu_Running;
	const char *why = "quit";
	uint64_t held_ns = 0; /* wall time spent in the bootloader: not simulated */
	while (!stop_requested) {
		if (hold_until_ns) {
			uint64_t now = now_ns();
			if (now >= hold_until_ns) {
				held_ns += BOOTLOADER_HOLD_NS;
				hold_until_ns = 0;
			} else {
				struct timespec ts = {0, 1000000L};
				nanosleep(&ts, NULL);
				pty_service();
				control_service();
				fflush(stdout);
				continue;
			}
		}
		/* About 100 us of simulated time between services of the outside world. */
		const avr_cycle_count_t slice_end = avr->cycle + 1600;
		while (avr->cycle < slice_end) {
			state = avr_run(avr);
			if (state == cpu_Done || state == cpu_Crashed || awaiting_sync)
				break;
		}
		if (awaiting_sync)
			wait_for_sync();
		if (state == cpu_Done || state == cpu_Crashed) {
			why = state == cpu_Done ? "done" : "crashed";
			break;
		}
		pty_service();
		control_service();
		fflush(stdout);
		if (speed > 0) {
			const double sim_ns = (double)(avr->cycle - c0) * 1e9 / F_CPU_HZ / speed;
			const double wall_ns = (double)(now_ns() - t0 - held_ns);
			if (sim_ns > wall_ns + 1e6) { /* more than 1 ms ahead: wait for the world */
				struct timespec ts = {0, (long)(sim_ns - wall_ns)};
				if (ts.tv_nsec > 999999999L)
					ts.tv_nsec = 999999999L;
				nanosleep(&ts, NULL);
			}
		}
	}
	out("X %" PRIu64 " %s", (uint64_t)avr->cycle, why);
	fflush(stdout);
	if (link_path)
		unlink(link_path);
	if (pty_dropped)
		fprintf(stderr, "cdm_sil: %" PRIu64 " bytes to the pty dropped\n", pty_dropped);
	return state == cpu_Crashed ? 1 : 0;
}
