import { defineConfig } from "vite";

// The gateway serves dist/; `npm run dev` would need a proxy to it, which the project does not use.
export default defineConfig({
  build: { outDir: "dist", emptyOutDir: true, sourcemap: false, chunkSizeWarningLimit: 400 },
});
