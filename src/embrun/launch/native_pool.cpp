// Worker threads of embrun.launch.native_pool: the chunks of one packed Warp CPU launch,
// taken from an atomic counter by the workers and the calling thread.
// Freestanding (Warp's clang, no system headers): declarations of what is used.
typedef unsigned long size_t;
typedef unsigned long pthread_t;
extern "C" int pthread_create(pthread_t*, const void*, void* (*)(void*), void*);
extern "C" int pthread_detach(pthread_t);
extern "C" long syscall(long, ...);
extern "C" void* memcpy(void*, const void*, size_t);

#define SYS_FUTEX 202
#define FUTEX_WAIT_PRIVATE 128
#define FUTEX_WAKE_PRIVATE 129
#define SEQ __ATOMIC_SEQ_CST

typedef void (*kernel_fn)(void*, void*);
enum { MAX_BOUNDS = 64, MAX_ARGS = 16384 };

struct Job {
    kernel_fn fn;
    const char* bounds; long bounds_size, shape_offset, size_offset;
    const char* args; long args_size, start_offset;
    long n, chunk, chunks;
};

static Job job;
static unsigned gen;       // even: the job is ready to take (or there is none); odd: being written
static int active;         // workers inside the job
static int alive;          // worker threads running
static int sleepers;       // workers waiting on the futex
static int stopping;
static long next_chunk;    // chunks taken
static long done_chunks;   // chunks finished
static unsigned long spin_cycles;

static void take_chunks() {
    char b[MAX_BOUNDS];
    char a[MAX_ARGS];
    memcpy(b, job.bounds, job.bounds_size);
    memcpy(a, job.args, job.args_size);
    for (;;) {
        long k = __atomic_fetch_add(&next_chunk, 1, SEQ);
        if (k >= job.chunks)
            return;
        long start = k * job.chunk;
        long dim = job.n - start < job.chunk ? job.n - start : job.chunk;
        *(int*)(a + job.start_offset) = (int)start;
        *(unsigned int*)(b + job.shape_offset) = (unsigned int)dim;
        *(size_t*)(b + job.size_offset) = (size_t)dim;
        job.fn(b, a);
        __atomic_fetch_add(&done_chunks, 1, SEQ);
    }
}

static void* worker(void*) {
    unsigned seen = __atomic_load_n(&gen, SEQ);
    for (;;) {
        unsigned g;
        unsigned long t0 = __builtin_ia32_rdtsc();
        for (;;) {
            if (__atomic_load_n(&stopping, SEQ)) {
                __atomic_fetch_sub(&alive, 1, SEQ);
                return 0;
            }
            g = __atomic_load_n(&gen, SEQ);
            if (g != seen && (g & 1) == 0)
                break;
            if (__builtin_ia32_rdtsc() - t0 < spin_cycles) {
                __builtin_ia32_pause();
                continue;
            }
            // announce the sleep, then sleep only if no job was published meanwhile
            __atomic_fetch_add(&sleepers, 1, SEQ);
            if (__atomic_load_n(&gen, SEQ) == g && !__atomic_load_n(&stopping, SEQ))
                syscall(SYS_FUTEX, &gen, FUTEX_WAIT_PRIVATE, g, (void*)0, (void*)0, 0);
            __atomic_fetch_sub(&sleepers, 1, SEQ);
            t0 = __builtin_ia32_rdtsc();
        }
        // enter the job; back out if the caller began writing the next one meanwhile
        __atomic_fetch_add(&active, 1, SEQ);
        if (__atomic_load_n(&gen, SEQ) != g) {
            __atomic_fetch_sub(&active, 1, SEQ);
            continue;
        }
        seen = g;
        take_chunks();
        __atomic_fetch_sub(&active, 1, SEQ);
    }
}

static void wake_all() {
    if (__atomic_load_n(&sleepers, SEQ) > 0)
        syscall(SYS_FUTEX, &gen, FUTEX_WAKE_PRIVATE, 0x7fffffff, (void*)0, (void*)0, 0);
}

extern "C" unsigned long embrun_pool_rdtsc() { return __builtin_ia32_rdtsc(); }

// start `count` worker threads (after embrun_pool_stop); returns how many started
extern "C" int embrun_pool_start(int count, unsigned long spin) {
    spin_cycles = spin;
    int started = 0;
    for (int i = 0; i < count; ++i) {
        pthread_t t;
        __atomic_fetch_add(&alive, 1, SEQ);
        if (pthread_create(&t, (void*)0, worker, (void*)0) != 0) {
            __atomic_fetch_sub(&alive, 1, SEQ);
            break;
        }
        pthread_detach(t);
        ++started;
    }
    return started;
}

// stop the workers and wait until they have left
extern "C" void embrun_pool_stop() {
    __atomic_store_n(&stopping, 1, SEQ);
    while (__atomic_load_n(&alive, SEQ) > 0) {
        syscall(SYS_FUTEX, &gen, FUTEX_WAKE_PRIVATE, 0x7fffffff, (void*)0, (void*)0, 0);
        __builtin_ia32_pause();
    }
    __atomic_store_n(&stopping, 0, SEQ);
}

// a forked child has none of the parent's threads
extern "C" void embrun_pool_after_fork() {
    alive = active = sleepers = stopping = 0;
}

// run fn over n threads in chunks of `chunk` on the workers and the calling thread
extern "C" void embrun_pool_run(kernel_fn fn, const char* bounds, long bounds_size, long shape_offset,
                                long size_offset, const char* args, long args_size, long start_offset,
                                long n, long chunk) {
    unsigned g = __atomic_load_n(&gen, SEQ);  // only the calling thread writes gen (it wraps)
    __atomic_store_n(&gen, g + 1, SEQ);
    while (__atomic_load_n(&active, SEQ) != 0)
        __builtin_ia32_pause();
    job.fn = fn;
    job.bounds = bounds; job.bounds_size = bounds_size;
    job.shape_offset = shape_offset; job.size_offset = size_offset;
    job.args = args; job.args_size = args_size; job.start_offset = start_offset;
    job.n = n; job.chunk = chunk; job.chunks = (n + chunk - 1) / chunk;
    __atomic_store_n(&next_chunk, 0, SEQ);
    __atomic_store_n(&done_chunks, 0, SEQ);
    __atomic_store_n(&gen, g + 2, SEQ);
    wake_all();
    take_chunks();
    while (__atomic_load_n(&done_chunks, SEQ) < job.chunks)
        __builtin_ia32_pause();
}
