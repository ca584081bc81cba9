// Runs Foxglove's parseJsonSchema (parseJsonSchema.bundle.js) over the schemas of a JSON file
// [{topic, name, schema}] and prints, per topic, {"ok": {datatype: [[name, type, isArray,
// isComplex, isConstant], ...]}} or {"error": message}.
const { parseJsonSchema } = require("./parseJsonSchema.bundle.js");
const fs = require("fs");
const out = {};
for (const { topic, name, schema } of JSON.parse(fs.readFileSync(process.argv[2], "utf8"))) {
  try {
    const dts = {};
    for (const [k, v] of parseJsonSchema(schema, name).datatypes) {
      dts[k] = v.definitions.map((f) => [f.name, f.type, !!f.isArray, !!f.isComplex, !!f.isConstant]);
    }
    out[topic] = { ok: dts };
  } catch (e) {
    out[topic] = { error: String(e.message) };
  }
}
process.stdout.write(JSON.stringify(out));
