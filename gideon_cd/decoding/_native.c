/* The state constraint's per-token inner loops in C (see native.py, which builds and loads this).
 *
 * Inside ``generate`` every logits-processor call starts with the CPU caches cold from the
 * forward pass, and each distinct Python, numpy or torch code path it touches costs
 * microseconds to fault back in. These functions do the three things the processor must do
 * each token (read the sampled token, walk the vocabulary's prefix table along the
 * continuation trie, write the allowed scores into the mask buffer) in one small piece of
 * code each. They work on exactly the Python objects the pure-Python path uses, so both
 * paths give the same result; decoding/state.py checks every precondition (device, dtype,
 * contiguity, sizes) before it hands an address over.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* read_int64(address, index) -> int: element ``index`` of a contiguous int64 buffer. */
static PyObject *read_int64(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "read_int64(address, index)");
        return NULL;
    }
    const int64_t *data = (const int64_t *)PyLong_AsVoidPtr(args[0]);
    Py_ssize_t index = PyLong_AsSsize_t(args[1]);
    if (PyErr_Occurred()) return NULL;
    return PyLong_FromLongLong(data[index]);
}

static int check_ids(const int64_t *ids, Py_ssize_t count, Py_ssize_t width) {
    for (Py_ssize_t k = 0; k < count; k++) {
        if (ids[k] < 0 || ids[k] >= width) {
            PyErr_Format(PyExc_IndexError, "token id %lld outside a row of %zd scores", (long long)ids[k], width);
            return -1;
        }
    }
    return 0;
}

/* mask_row(source, target, width, allowed, previous): target[i] = source[i] for i in allowed.
 *
 * ``target`` is a row of an all -inf buffer; ``previous`` (bytes of int64 ids) are the
 * positions it set last time and are put back to -inf first, unless they are ``allowed``
 * itself (the same object: overwritten anyway); ``None`` means the row's contents are
 * unknown, and the whole row is filled with -inf. Rows are float32, ``width`` long. */
static PyObject *mask_row(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5 || !PyBytes_Check(args[3]) || (args[4] != Py_None && !PyBytes_Check(args[4]))) {
        PyErr_SetString(PyExc_TypeError, "mask_row(source, target, width, allowed: bytes, previous: bytes | None)");
        return NULL;
    }
    const float *source = (const float *)PyLong_AsVoidPtr(args[0]);
    float *target = (float *)PyLong_AsVoidPtr(args[1]);
    Py_ssize_t width = PyLong_AsSsize_t(args[2]);
    if (PyErr_Occurred()) return NULL;
    const int64_t *allowed = (const int64_t *)PyBytes_AS_STRING(args[3]);
    Py_ssize_t n_allowed = PyBytes_GET_SIZE(args[3]) / (Py_ssize_t)sizeof(int64_t);
    if (check_ids(allowed, n_allowed, width) < 0) return NULL;
    if (args[4] == Py_None) {
        for (Py_ssize_t i = 0; i < width; i++) target[i] = -INFINITY;
    } else if (args[4] != args[3]) {
        const int64_t *previous = (const int64_t *)PyBytes_AS_STRING(args[4]);
        Py_ssize_t n_previous = PyBytes_GET_SIZE(args[4]) / (Py_ssize_t)sizeof(int64_t);
        if (check_ids(previous, n_previous, width) < 0) return NULL;
        for (Py_ssize_t k = 0; k < n_previous; k++) target[previous[k]] = -INFINITY;
    }
    for (Py_ssize_t k = 0; k < n_allowed; k++) target[allowed[k]] = source[allowed[k]];
    Py_RETURN_NONE;
}

/* ---- the vocabulary trie ---------------------------------------------------------------------
 *
 * Every prefix of every token text is a node; node 0 is the empty prefix. Edges live in one
 * open-addressing hash table keyed by (parent node, character), so following a character
 * costs one probe into a compact array, and each node records the ids of the tokens spelled
 * exactly so and whether longer tokens start there. A few tens of MB for 150,000 tokens,
 * against the hundreds of MB of Python objects a dict-based table spreads over: inside
 * generate, with the caches cold, what a walk costs is the cache lines it touches. */

typedef struct {
    uint64_t key; /* (parent << 21 | character) + 1; 0 marks an empty slot */
    int64_t target;
} Edge;

typedef struct {
    int64_t id_start; /* into ids */
    int32_t id_count;
    int32_t longer; /* whether longer tokens start here */
} Node;

typedef struct {
    Edge *edges;
    uint64_t edge_mask;
    int edge_shift;
    Node *nodes;
    int64_t n_nodes;
    int64_t *ids;
    int64_t n_ids;
} VocabTrie;

#define TRIE_CAPSULE "gideon_cd.VocabTrie"

static uint64_t edge_key(int64_t parent, Py_UCS4 ch) { return (((uint64_t)parent << 21) | (uint64_t)ch) + 1; }

static uint64_t edge_slot(const VocabTrie *trie, uint64_t key) {
    return (key * 0x9E3779B97F4A7C15ULL) >> trie->edge_shift;
}

static int64_t trie_child(const VocabTrie *trie, int64_t parent, Py_UCS4 ch) {
    uint64_t key = edge_key(parent, ch);
    for (uint64_t slot = edge_slot(trie, key);; slot = (slot + 1) & trie->edge_mask) {
        const Edge *edge = &trie->edges[slot];
        if (edge->key == key) return edge->target;
        if (edge->key == 0) return -1;
    }
}

static void trie_free(VocabTrie *trie) {
    if (trie == NULL) return;
    PyMem_RawFree(trie->edges);
    PyMem_RawFree(trie->nodes);
    PyMem_RawFree(trie->ids);
    PyMem_RawFree(trie);
}

static void trie_capsule_free(PyObject *capsule) { trie_free(PyCapsule_GetPointer(capsule, TRIE_CAPSULE)); }

/* build_vocab_trie(strings: list[str], ids: list[tuple[int, ...]]) -> capsule: the trie of
 * distinct token texts ``strings`` (each a non-empty str) and the ids spelled as each. */
static PyObject *build_vocab_trie(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2 || !PyList_Check(args[0]) || !PyList_Check(args[1]) ||
        PyList_GET_SIZE(args[0]) != PyList_GET_SIZE(args[1])) {
        PyErr_SetString(PyExc_TypeError, "build_vocab_trie(strings: list[str], ids: list[tuple[int, ...]])");
        return NULL;
    }
    PyObject *strings = args[0], *idsets = args[1];
    Py_ssize_t n = PyList_GET_SIZE(strings);
    int64_t bound = 1, total_ids = 0; /* nodes: at most one per character, plus the root */
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *text = PyList_GET_ITEM(strings, i), *tokens = PyList_GET_ITEM(idsets, i);
        if (!PyUnicode_Check(text) || !PyTuple_Check(tokens)) {
            PyErr_SetString(PyExc_TypeError, "strings must be str and ids tuples of ints");
            return NULL;
        }
        bound += PyUnicode_GET_LENGTH(text);
        total_ids += PyTuple_GET_SIZE(tokens);
    }
    VocabTrie *trie = PyMem_RawCalloc(1, sizeof(VocabTrie));
    if (trie == NULL) return PyErr_NoMemory();
    int bits = 4;
    while (((uint64_t)1 << bits) < (uint64_t)(bound + bound / 2)) bits++; /* load factor at most 2/3 */
    trie->edge_mask = ((uint64_t)1 << bits) - 1;
    trie->edge_shift = 64 - bits;
    trie->edges = PyMem_RawCalloc((size_t)1 << bits, sizeof(Edge));
    trie->nodes = PyMem_RawCalloc((size_t)bound, sizeof(Node));
    trie->ids = PyMem_RawMalloc((size_t)(total_ids > 0 ? total_ids : 1) * sizeof(int64_t));
    if (trie->edges == NULL || trie->nodes == NULL || trie->ids == NULL) {
        trie_free(trie);
        return PyErr_NoMemory();
    }
    trie->n_nodes = 1;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *text = PyList_GET_ITEM(strings, i), *tokens = PyList_GET_ITEM(idsets, i);
        Py_ssize_t length = PyUnicode_GET_LENGTH(text);
        int64_t node = 0;
        for (Py_ssize_t k = 0; k < length; k++) {
            Py_UCS4 ch = PyUnicode_READ_CHAR(text, k);
            int64_t child = trie_child(trie, node, ch);
            if (child < 0) {
                uint64_t key = edge_key(node, ch), slot = edge_slot(trie, key);
                while (trie->edges[slot].key != 0) slot = (slot + 1) & trie->edge_mask;
                child = trie->n_nodes++;
                trie->edges[slot].key = key;
                trie->edges[slot].target = child;
                trie->nodes[node].longer = 1;
            }
            node = child;
        }
        Node *exact = &trie->nodes[node];
        exact->id_start = trie->n_ids;
        exact->id_count = (int32_t)PyTuple_GET_SIZE(tokens);
        for (Py_ssize_t k = 0; k < exact->id_count; k++) {
            long long id = PyLong_AsLongLong(PyTuple_GET_ITEM(tokens, k));
            if (id == -1 && PyErr_Occurred()) {
                trie_free(trie);
                return NULL;
            }
            trie->ids[trie->n_ids++] = id;
        }
    }
    PyObject *capsule = PyCapsule_New(trie, TRIE_CAPSULE, trie_capsule_free);
    if (capsule == NULL) trie_free(trie);
    return capsule;
}

/* One level of walk_vocab. Returns -1 on error. */
static int walk_level(const VocabTrie *trie, PyObject *pos, int64_t vnode, PyObject *found, PyObject *crossings) {
    Py_ssize_t it = 0;
    PyObject *ch, *next;
    while (PyDict_Next(pos, &it, &ch, &next)) {
        if (!PyUnicode_Check(ch) || PyUnicode_GET_LENGTH(ch) != 1) {
            PyErr_SetString(PyExc_TypeError, "trie keys must be single characters");
            return -1;
        }
        int64_t child = trie_child(trie, vnode, PyUnicode_READ_CHAR(ch, 0));
        if (child < 0) continue; /* no token text goes on with this character */
        const Node *info = &trie->nodes[child];
        if (info->id_count > 0) {
            Py_ssize_t size = PyByteArray_GET_SIZE(found), extra = (Py_ssize_t)info->id_count * 8;
            if (PyByteArray_Resize(found, size + extra) < 0) return -1;
            memcpy(PyByteArray_AS_STRING(found) + size, trie->ids + info->id_start, (size_t)extra);
        }
        if (!info->longer) continue;
        int status;
        if (PyDict_Check(next)) {
            status = walk_level(trie, next, child, found, crossings);
        } else { /* an action's end: longer tokens run on into the successor's trie */
            PyObject *pair = Py_BuildValue("(LO)", (long long)child, next);
            status = pair == NULL ? -1 : PyList_Append(crossings, pair);
            Py_XDECREF(pair);
        }
        if (status < 0) return -1;
    }
    return 0;
}

/* walk_vocab(trie, pos, vnode, found) -> crossings.
 *
 * Appends to ``found`` (a bytearray of int64 ids) every token whose text, continuing the
 * prefix at vocabulary node ``vnode``, is a path from the continuation-trie position ``pos``
 * (a dict of character -> dict or action end). Returns the ``(vnode, action_end)`` pairs
 * where longer tokens run past an action's end, for the caller to continue in the
 * successor node's trie. */
static PyObject *walk_vocab(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 4 || !PyDict_Check(args[1]) || !PyByteArray_Check(args[3])) {
        PyErr_SetString(PyExc_TypeError, "walk_vocab(trie, pos: dict, vnode: int, found: bytearray)");
        return NULL;
    }
    const VocabTrie *trie = PyCapsule_GetPointer(args[0], TRIE_CAPSULE);
    if (trie == NULL) return NULL;
    int64_t vnode = PyLong_AsLongLong(args[2]);
    if (vnode == -1 && PyErr_Occurred()) return NULL;
    if (vnode < 0 || vnode >= trie->n_nodes) {
        PyErr_SetString(PyExc_IndexError, "vocabulary node out of range");
        return NULL;
    }
    PyObject *crossings = PyList_New(0);
    if (crossings == NULL) return NULL;
    if (walk_level(trie, args[1], vnode, args[3], crossings) < 0) {
        Py_DECREF(crossings);
        return NULL;
    }
    return crossings;
}

static PyMethodDef methods[] = {
    {"read_int64", (PyCFunction)(void (*)(void))read_int64, METH_FASTCALL, "Element of an int64 buffer."},
    {"mask_row", (PyCFunction)(void (*)(void))mask_row, METH_FASTCALL, "Copy allowed scores into a -inf row."},
    {"build_vocab_trie", (PyCFunction)(void (*)(void))build_vocab_trie, METH_FASTCALL, "The vocabulary trie."},
    {"walk_vocab", (PyCFunction)(void (*)(void))walk_vocab, METH_FASTCALL, "Tokens spelling a trie path."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_gideon_native", NULL, -1, methods};

PyMODINIT_FUNC PyInit__gideon_native(void) { return PyModule_Create(&module); }
